"""The contact rule on the DOB estimate: silent at rest, firing within ms of a contact."""

from __future__ import annotations

import math

import numpy as np

from cdm_ros.estimation.dob import DisturbanceObserver
from cdm_ros.runtime.contact_detection import (
    DEFAULT_DETECTOR,
    ContactDetector,
    observer_noise_gain,
)
from cdm_ros.sim.sensors import SensorNoise
from cdm_ros.sim.stream import SimStream


def test_thresholds_are_multiples_of_the_observer_noise() -> None:
    assert math.isclose(observer_noise_gain(100.0, 1e-3), math.sqrt(0.1 / 1.9))
    d = ContactDetector.from_noise(SensorNoise(0.1, 0.25, 0.0125), k_sigma=10.0)
    assert math.isclose(d.force_threshold_n, 10 * math.sqrt(3) * 0.25 * math.sqrt(0.1 / 1.9))
    assert math.isclose(d.torque_threshold_nm, 10 * 0.1 * math.sqrt(0.1 / 1.9))
    assert 0.9 < DEFAULT_DETECTOR.force_threshold_n < 1.1
    assert 0.2 < DEFAULT_DETECTOR.torque_threshold_nm < 0.25
    w = np.zeros(13)
    assert not d.in_contact(w)
    w[8] = 1.0
    assert d.in_contact(w) and d.in_contact(np.vstack([np.zeros(13), w]))
    w[8], w[3] = 0.0, -0.3
    assert d.in_contact(w)
    assert not d.in_contact(np.vstack([w, np.zeros(13)]))  # the window's last sample


def test_rule_on_simulated_stream() -> None:
    """No false alarm at rest (noise), detection within 5 ms of every contact onset,
    and the contact's end seen within 60 ms (the window's length)."""
    stream = SimStream(seed=3, scenarios=3, pause_s=0.2)
    segments = list(stream.segments())
    q, qd, tau, ft, n = (np.concatenate([getattr(s, a) for s in segments]) for a in
                         ("q", "qd", "tau_joint", "wrench_mount", "n_contacts"))
    w = DisturbanceObserver().run(q, qd, tau, ft)
    detected = np.array([DEFAULT_DETECTOR.in_contact(row) for row in w])
    onsets = np.flatnonzero((n[1:] > 0) & (n[:-1] == 0)) + 1
    ends = np.flatnonzero((n[1:] == 0) & (n[:-1] > 0)) + 1
    assert len(onsets) == 3 and len(ends) == 3
    for k in onsets:
        assert detected[k + 5: k + 300].all(), "contact not detected throughout"
    for k in ends:
        assert not detected[k + 60: k + 200].any(), "rest detected as contact"
    assert not detected[:onsets[0]].any()
