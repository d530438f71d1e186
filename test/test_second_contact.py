"""The pair search (cdm_ros/inference/second_contact.py) is anytime: chunked by
contact-1 start, the most populated clusters first, and a deadline stops it early."""

from __future__ import annotations

import time

import numpy as np
from test_refinement import blob_case

import cdm_ros.inference.second_contact as second_contact
from cdm_ros.inference.refinement import Refinement


def _case(seed: int = 5):
    """test_refinement's blob case, its samples projected (the pair search's input)."""
    sc, _, _, w, samples = blob_case(seed)
    refinement = Refinement()
    contacts = refinement.checker.project(sc.q0, samples)
    refinement.checker.kin.update(sc.q0)
    return refinement, w, contacts


def test_without_a_deadline_the_chunking_does_not_change_the_pairs(monkeypatch):
    refinement, w, contacts = _case()
    search = refinement.second
    _, chunked = search.search_pairs(refinement.checker.kin, w, contacts, 16)
    monkeypatch.setattr(second_contact, "PAIR_SEARCH_CHUNK", 10**6)
    _, whole = search.search_pairs(refinement.checker.kin, w, contacts, 16)
    assert chunked.shape == (16, 2) and np.array_equal(chunked, whole)


def test_past_the_deadline_one_chunk_of_starts_is_costed_the_largest_clusters_first(
        monkeypatch):
    refinement, w, contacts = _case()
    search, kin = refinement.second, refinement.checker.kin
    costed: list[np.ndarray] = []
    grid_costs = search.refiner.grid_costs

    def counting(kin, w_hat, links, points, firsts):
        costed.append(np.asarray(firsts))
        return grid_costs(kin, w_hat, links, points, firsts)

    monkeypatch.setattr(search.refiner, "grid_costs", counting)
    _, rows = search.search_pairs(kin, w, contacts, 16, deadline_s=time.perf_counter())
    assert len(costed) == 1 and len(costed[0]) == second_contact.PAIR_SEARCH_CHUNK
    assert set(rows[:, 0]) <= set(costed[0]) and len(rows) == 16
    costed.clear()
    search.search_pairs(kin, w, contacts, 16)  # no deadline: every start
    starts = np.concatenate(costed)
    assert len(costed) > 1 and len(set(starts)) == len(starts)
    # the blob around contact 1 holds 24 of the 64 samples: its starts come first
    blob = np.arange(24)
    assert np.isin(costed[0], blob).sum() > np.isin(costed[-1], blob).sum()


def _pushing(search, kin, w, pool, rows):
    from cdm_ros.qp.friction_cone import pyramid

    links = pool.links[rows]
    _, forces, resid = search.refiner.solve_forces(kin, w, links, pool.points[rows])
    facets = pyramid(-pool.normals[rows].reshape(-1, 3), search.mu, search.edges)[1]
    facets = facets.reshape(len(rows), 2, -1, 3)
    inside = (np.einsum("pcjk,pck->pcj", facets, forces) >= -1e-6).all(axis=(1, 2))
    return inside, (resid**2).sum(1)


def test_pairs_whose_forces_push_rank_before_those_that_pull():
    refinement, w, contacts = _case(seed=3)
    search, kin = refinement.second, refinement.checker.kin
    pool, rows = search.search_pairs(kin, w, contacts, 32)
    pushing, _ = _pushing(search, kin, w, pool, rows)
    assert pushing[0] and not np.any(pushing[1:] & ~pushing[:-1])  # pushing, then pulling
    search.pushing_first = False
    _, plain = search.search_pairs(kin, w, contacts, 32)
    plain_pushing, plain_cost = _pushing(search, kin, w, pool, plain)
    assert np.all(np.diff(plain_cost) >= -1e-9 * plain_cost.max())  # least squares only
    assert not plain_pushing.all()  # this case has pulling pairs among the best


def test_kmeans_pairs_recluster_labels_that_leave_a_cluster_empty():
    """A dual estimate whose labels name one cluster only (a single estimate's, given two
    centres) still gets pairs: the samples are clustered into two again."""
    from cdm_ros.inference.engine import ContactEstimate
    from cdm_ros.inference.second_contact import kmeans_pairs

    rng = np.random.default_rng(0)
    samples = np.concatenate([rng.normal(0, 0.01, (32, 3)), rng.normal(0.3, 0.01, (32, 3))])
    est = ContactEstimate(samples, 2, 0.9, samples[[0, 40]], False, 0.0,
                          labels=np.zeros(64, dtype=int))
    pairs = kmeans_pairs(est, 8)
    assert pairs.shape == (8, 2)
    assert (samples[pairs[:, 0], 0] < 0.15).all() != (samples[pairs[:, 1], 0] < 0.15).all()


def test_contacts_are_apart_on_different_links_or_five_cm_apart_on_one():
    point = np.zeros(3)
    near, far = np.array([0.02, 0.0, 0.0]), np.array([0.06, 0.0, 0.0])
    assert not second_contact.apart(3, point, 3, near)  # contact 1 again
    assert second_contact.apart(3, point, 3, far)
    assert second_contact.apart(3, point, 4, near)  # across the joint: two contacts
    rows = second_contact.apart(3, point, np.array([3, 3, 4]), np.stack([near, far, near]))
    assert rows.tolist() == [False, True, True]
