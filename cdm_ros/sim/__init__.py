"""Simulated Gen3: contact scenarios, MuJoCo rollout, sensor noise, worlds, the replay stream.

`scenario` draws contacts, `simulator` rolls them out in MuJoCo, `sensors` corrupts the
readings with the noise model of `cdm_ros.sensor_noise`, `world` perturbs the world
(force drift, model error, sensor offsets, gaps), `stream` turns rollouts into the
1 kHz samples the simulated driver node publishes. The estimators never import it.
"""
