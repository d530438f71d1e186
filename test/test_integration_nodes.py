"""The four real nodes and the recorder over DDS on localhost, in two compositions:
the nodes as separate processes, and dob_node + cdm_node + qp_checker_node in one
(`composed_node --qp-checker`: the DOB's estimates handed to cdm_node without DDS,
qp_checker in a thread of its own). Every test runs on both.

Simulated contact scenarios (real-time factor 0.25) until cdm_node has published
MIN_ESTIMATES clouds, however long the machine takes for them (a few seconds on an idle
machine, several times that on a slower or loaded one), then:
- every due cycle of cdm_node (a tick of its 16 ms timer) is accounted for: served,
  merged into the next one, or pending at shutdown; every served cycle published or was
  skipped with a known reason; and what it says it published is what the bag holds.
  No rate is asserted: a rate depends on the machine and on what else runs (it is a
  benchmark figure: `cdm demo`, `cdm bench`), the accounting does not;
- the k-means markers land near the true contacts: median, over every marker array
  with a true contact at its stamp, of the distance from each true contact to the
  nearest marker < 10 cm. Why 10 cm: a briefly (CPU, minutes) trained model reaches a
  few cm of M-RMSE (shared/design/MEASUREMENTS.md: 2.3-4.7 cm) and its centres are
  coarser than its best sample, while a broken frame, unit or stamp pairing puts the
  markers tens of cm away (the arm spans about 1 m);
- the recorded bag scores: `cdm score` gives every row and key, and no message lost.
Runs the shipped models (`default_model_dir()`); skips, saying so, only when a checkout
has none.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from cdm_ros.bag.reader import BagReader
from cdm_ros.demo import Pipeline, PipelineConfig
from cdm_ros.eval.score import ROW_KEYS, RUNTIME_KEYS, STATE_ROWS, lost_messages, score_bag
from cdm_ros.nodes.testing import find_models
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.inference_runtime import SKIP_REASONS
from cdm_ros.runtime.pointcloud import unpack
from cdm_ros.runtime.stamps import stamp_to_ns

RTF = 0.25
MIN_ESTIMATES = 50
"""Clouds the run lasts for (the recorder, subscribed before the simulator starts, holds
at least these)."""
ESTIMATES_TIMEOUT_S = 240.0
MAX_MEDIAN_DISTANCE_M = 0.10


def model_dir() -> str:
    folder, why_not = find_models()
    if folder is None:
        pytest.skip(why_not)
    return folder


@pytest.fixture(scope="module", params=["separate", "dob_cdm_qp"])
def run(request, tmp_path_factory):
    models = model_dir()
    bag = tmp_path_factory.mktemp(f"integration_{request.param}") / "bag"
    # The paper's loop (refine off): on this 2-core machine the five processes share the
    # cores with the test itself, and the refinement's p99 does not fit 16 ms yet (it is
    # measured by `cdm bench`, inference_refined_ms); the refined node is exercised by
    # `cdm demo` (test_cli) and the refinement itself by test_refine.py.
    cfg = PipelineConfig(bag=bag, seed=2, real_time_factor=RTF, scenarios=0, pause_s=0.2,
                         model_dir=models, startup_timeout_s=90.0, refine=False,
                         composition=request.param)
    pipeline = Pipeline(cfg)
    try:
        pipeline.start()
        # The run's length is a number of estimates, not of seconds: how many cycles a
        # second holds depends on the machine (it is a benchmark figure).
        pipeline.wait_for_estimates(count=MIN_ESTIMATES, clouds=True,
                                    timeout_s=ESTIMATES_TIMEOUT_S)
        status = pipeline.stop()
    except BaseException:
        pipeline.kill_all()
        raise
    assert all(v == 0 for v in status.values()), (status, pipeline.logs(40))
    return bag, pipeline


def cdm_counts(pipeline) -> dict:
    return json.loads((pipeline.cfg.aux / "counts" / "cdm.json").read_text())


def test_every_due_cycle_is_published_or_skipped_with_a_reason(run) -> None:
    bag, pipeline = run
    counts = cdm_counts(pipeline)
    final = counts["final"]
    assert final["due_cycles"] == (final["served_cycles"] + final["merged_ticks"]
                                   + final["pending_ticks"]), final
    assert final["served_cycles"] == final["cycles"], final
    published_cycles = (final["contact_cycles"] + final["no_contact_cycles"]
                        + final["onset_cycles"])
    assert final["cycles"] == published_cycles + final["skipped_cycles"], final
    assert final["skipped_cycles"] == sum(final[f"skipped.{r}"] for r in SKIP_REASONS)
    assert final["contact_cycles"] >= MIN_ESTIMATES, pipeline.logs(40)
    with BagReader(bag) as reader:
        recorded = reader.counts
    assert recorded[T.CONTACT_SAMPLES.name] == final["contact_cycles"]
    assert recorded[T.CONTACT_STATE.name] == published_cycles
    assert recorded[T.CONTACT_MARKERS.name] == published_cycles
    assert counts["published"][T.CONTACT_SAMPLES.name] == final["contact_cycles"]


def test_every_cloud_comes_with_its_inputs_and_is_scored_or_counted(run) -> None:
    """cdm_node publishes what each cloud was estimated from, with the cloud's stamp, and
    qp_checker_node (inputs:=cdm, its default) scores the clouds from those alone: every
    cloud is scored, dropped (counted by reason) or pending at the end."""
    bag, pipeline = run
    stamps: dict[str, list[int]] = {}
    topics = [T.CONTACT_SAMPLES.name, T.CONTACT_INPUT_JOINTS.name,
              T.CONTACT_INPUT_WRENCH.name, T.CONTACT_SCORE.name]
    with BagReader(bag) as reader:
        for m in reader.messages(topics):
            stamps.setdefault(m.topic, []).append(stamp_to_ns(m.msg.header.stamp))
            if m.topic == T.CONTACT_INPUT_JOINTS.name:
                assert len(m.msg.position) == len(m.msg.effort) == 7
                assert list(m.msg.name) == list(T.JOINT_NAMES)
            if m.topic == T.CONTACT_INPUT_WRENCH.name:
                assert m.msg.header.frame_id == T.BASE_FRAME
    clouds = stamps[T.CONTACT_SAMPLES.name]
    assert len(clouds) >= MIN_ESTIMATES
    assert stamps[T.CONTACT_INPUT_JOINTS.name] == clouds
    assert stamps[T.CONTACT_INPUT_WRENCH.name] == clouds
    scored = stamps.get(T.CONTACT_SCORE.name, [])
    assert set(scored) <= set(clouds) and len(scored) > 0
    final = json.loads((pipeline.cfg.aux / "counts" / "qp_checker.json").read_text())["final"]
    assert final["scored"] == len(scored)
    assert final["scored"] + final["dropped_clouds"] + final["pending_clouds"] == len(clouds)


def test_each_cloud_is_estimated_from_the_published_dob_estimates(run) -> None:
    """What cdm_node says a cloud was estimated from (/contact_inputs/*) is exactly what
    dob_node published at that stamp (/external_*) and the joint positions of
    /joint_states: in one process the DOB hands its estimates over without DDS, and
    they must be the published ones."""
    bag, _ = run
    topics = [T.JOINT_STATES.name, T.EXTERNAL_JOINT_TORQUE.name,
              T.EXTERNAL_BASE_WRENCH.name, T.CONTACT_INPUT_JOINTS.name,
              T.CONTACT_INPUT_WRENCH.name]
    by_topic: dict[str, dict[int, np.ndarray]] = {t: {} for t in topics}
    with BagReader(bag) as reader:
        for m in reader.messages(topics):
            stamp = stamp_to_ns(m.msg.header.stamp)
            if m.topic in (T.EXTERNAL_BASE_WRENCH.name, T.CONTACT_INPUT_WRENCH.name):
                f, t = m.msg.wrench.force, m.msg.wrench.torque
                value = np.array([f.x, f.y, f.z, t.x, t.y, t.z])
            elif m.topic == T.JOINT_STATES.name:
                value = np.array(m.msg.position)
            elif m.topic == T.EXTERNAL_JOINT_TORQUE.name:
                value = np.array(m.msg.effort)
            else:
                value = np.concatenate([m.msg.position, m.msg.effort])
            by_topic[m.topic][stamp] = value
    used = by_topic[T.CONTACT_INPUT_JOINTS.name]
    assert len(used) >= MIN_ESTIMATES
    for stamp, value in used.items():
        np.testing.assert_array_equal(value[:7], by_topic[T.JOINT_STATES.name][stamp])
        np.testing.assert_array_equal(value[7:],
                                      by_topic[T.EXTERNAL_JOINT_TORQUE.name][stamp])
        np.testing.assert_array_equal(by_topic[T.CONTACT_INPUT_WRENCH.name][stamp],
                                      by_topic[T.EXTERNAL_BASE_WRENCH.name][stamp])


def test_markers_land_near_the_true_contacts(run) -> None:
    bag, _ = run
    truth, distances = {}, []
    with BagReader(bag) as reader:
        for m in reader.messages([T.CONTACT_TRUTH.name]):
            cols = unpack(m.msg)
            truth[stamp_to_ns(m.msg.header.stamp)] = np.stack([cols[k] for k in "xyz"], 1)
        for m in reader.messages([T.CONTACT_MARKERS.name]):
            spheres = [mk for mk in m.msg.markers if mk.type == 2 and mk.action == 0]
            if not spheres:
                continue
            assert all(mk.header.frame_id == "base_link" for mk in spheres)
            points = truth.get(stamp_to_ns(spheres[0].header.stamp))
            if points is None or not len(points):
                continue
            centres = np.array([[mk.pose.position.x, mk.pose.position.y,
                                 mk.pose.position.z] for mk in spheres])
            d = np.linalg.norm(points[:, None] - centres[None], axis=2).min(axis=1)
            distances.extend(d.tolist())
    assert len(distances) > 20
    median = float(np.median(distances))
    assert median < MAX_MEDIAN_DISTANCE_M, f"median distance {median * 100:.1f} cm"


def test_bag_scores(run) -> None:
    bag, pipeline = run
    report = score_bag(bag)
    assert set(report["rows"]) == set(STATE_ROWS)
    for row in report["rows"].values():
        assert set(row) == set(ROW_KEYS)
    assert set(report["runtime"]) == set(RUNTIME_KEYS)
    assert report["rows"]["all"]["windows"] > 20
    assert report["runtime"]["latency_p50_ms"] > 0
    assert set(report["topics"]) == {t.name for t in T.ALL_TOPICS}
    assert lost_messages(report) == {}, json.dumps(report["topics"], indent=1)
    assert os.path.isfile(pipeline.cfg.aux / "counts" / "cdm.json")
