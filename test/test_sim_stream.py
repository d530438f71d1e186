"""The simulated stream: rest / scenario order, lengths, truth, and seed determinism."""

from __future__ import annotations

import numpy as np

from cdm_ros.constants import SECOND_CONTACT_STEP, TRAJECTORY_STEPS
from cdm_ros.sim.stream import SimStream


def test_segments_order_lengths_and_truth() -> None:
    segs = list(SimStream(seed=1, scenarios=2, pause_s=0.05).segments())
    assert [s.kind for s in segs] == ["rest", "scenario", "rest", "scenario", "rest"]
    assert [len(s) for s in segs] == [50, TRAJECTORY_STEPS, 50, TRAJECTORY_STEPS, 50]
    for rest in segs[::2]:
        assert not rest.n_contacts.any()
        assert np.ptp(rest.q, axis=0).max() < 1e-9  # at rest
        assert rest.truth(0)[0].shape == (0, 3)
    for s, rest in ((segs[1], segs[0]), (segs[3], segs[2])):
        np.testing.assert_allclose(rest.q[0], s.q[0])  # rest at the scenario's q0
        assert s.n_contacts[0] == 1
        assert set(np.unique(s.n_contacts)) <= {1, 2}
        if s.n_contacts.max() == 2:
            assert s.n_contacts[SECOND_CONTACT_STEP] == 2
            assert s.n_contacts[SECOND_CONTACT_STEP - 1] == 1
        points, forces, links = s.truth(TRAJECTORY_STEPS - 1)
        assert points.shape == forces.shape and len(links) == len(points)
        assert np.all((10 - 1e-9 <= np.linalg.norm(forces, axis=1))
                      & (np.linalg.norm(forces, axis=1) <= 25 + 1e-9))
    np.testing.assert_allclose(segs[4].q[0], segs[3].q[0])  # final rest: last scenario


def test_same_seed_same_stream() -> None:
    a = next(iter(SimStream(seed=5, scenarios=1, pause_s=0.0).segments()))
    b = next(iter(SimStream(seed=5, scenarios=1, pause_s=0.0).segments()))
    c = next(iter(SimStream(seed=6, scenarios=1, pause_s=0.0).segments()))
    assert a.kind == "scenario"
    np.testing.assert_array_equal(a.tau_joint, b.tau_joint)
    assert not np.array_equal(a.q[0], c.q[0])
