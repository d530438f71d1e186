"""Sensor noise model of the simulated Gen3: joint torque sensors and the base F/T sensor.

The definition (`SensorNoise`, its default values and `corrupt`) lives in
`cdm_ros.sensor_noise`, outside the simulator, because the estimators weight their
residuals with the same model and must not import `cdm_ros.sim`. The simulator draws
its noise from `DEFAULT_NOISE` (0.1 N m per joint; ATI Mini85: 0.25 N and 0.0125 N m per
axis), the values the estimators assume by default.
"""

from __future__ import annotations

from cdm_ros.sensor_noise import DEFAULT_NOISE, NOISE_FREE, SensorNoise

__all__ = ["DEFAULT_NOISE", "NOISE_FREE", "SensorNoise"]
