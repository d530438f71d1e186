"""`cdm score`: truth states, the paper's metrics and the topic table, on a made-up bag."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
from rclpy.serialization import serialize_message
from std_msgs.msg import Int8

from cdm_ros.bag.writer import BagWriter
from cdm_ros.eval import score_cli
from cdm_ros.eval.score import ROW_KEYS, RUNTIME_KEYS, STATE_ROWS, score_bag, truth_state
from cdm_ros.nodes.cdm_node import markers_msg
from cdm_ros.nodes.messages import cloud_msg, diagnostic_array, diagnostic_status
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.pointcloud import pack_truth, pack_xyz

MS = 1_000_000
T0 = 1_000 * MS
P1 = np.array([0.3, 0.0, 0.5])
P2 = np.array([0.0, 0.2, 0.7])
OFFSET = np.array([0.01, 0.0, 0.0])
"""Where the made-up samples and centres are: 1 cm from the truth along x."""


def test_truth_state() -> None:
    assert truth_state(0, 1) == "none"
    assert truth_state(1, 1) == truth_state(1, None) == "single"
    assert truth_state(1, 0) == truth_state(2, 0) == "onset"  # began inside the window
    assert truth_state(2, 1) == truth_state(2, None) == "trans_dual"
    assert truth_state(2, 2) == "steady_dual"


def make_bag(path, lose_one: bool = False) -> None:
    """300 ms: no contact to 50 ms, contact 1 from 50 ms, contact 2 from 150 ms; cycles
    every 16 ms from 60 ms; samples 1 cm (x) from the truth; a wrong n_c at one cycle."""
    w = BagWriter(path, T.ALL_TOPICS)
    for k in range(300):
        n = 0 if k < 50 else (1 if k < 150 else 2)
        pts, f = np.array([P1, P2][:n]).reshape(-1, 3), np.full((n, 3), 5.0)
        w.write(T.CONTACT_TRUTH.name, T0 + k * MS, serialize_message(
            cloud_msg(T0 + k * MS, pack_truth(pts, f, np.arange(n)))))
    published = {"/contact_markers": 0, "/contact_samples": 0, "/contact_score": 0,
                 "/contact_state": 0}
    for k in range(10, 300, 16):
        stamp = T0 + k * MS
        n_true = 0 if k < 50 else (1 if k < 150 else 2)
        n_pred = n_true if k != 170 else 1
        centres = np.array([P1, P2][:n_pred]) + OFFSET if n_pred else None
        w.write(T.CONTACT_MARKERS.name, stamp + 5 * MS, serialize_message(
            markers_msg(stamp, centres)))
        w.write(T.CONTACT_STATE.name, stamp + 5 * MS, serialize_message(Int8(data=n_pred)))
        published["/contact_markers"] += 1
        published["/contact_state"] += 1
        if n_pred:
            cloud = np.repeat(np.array([P1, P2][:n_pred]), 32, axis=0) + OFFSET
            w.write(T.CONTACT_SAMPLES.name, stamp + 5 * MS,
                    serialize_message(cloud_msg(stamp, pack_xyz(cloud))))
            status = diagnostic_status("clusters", {"qp_error": 0.5})
            best = diagnostic_status("best_of_samples", {"qp_error": 0.25})
            w.write(T.CONTACT_SCORE.name, stamp + 6 * MS,
                    serialize_message(diagnostic_array(stamp, [status, best])))
            published["/contact_samples"] += 1
            published["/contact_score"] += 1
    if lose_one:
        published["/contact_state"] += 1
    w.close(published={
        "cdm": {"node": "cdm", "published": {k: v for k, v in published.items()
                                             if k != "/contact_score"},
                "final": {"inference_latency.p50_ms": 9.0, "inference_latency.p99_ms": 15.0,
                          "deadline_misses": 2, "skipped_cycles": 4}},
        "qp_checker": {"node": "qp_checker",
                       "published": {"/contact_score": published["/contact_score"]}},
        "sim_driver": {"node": "sim_driver", "published": {"/contact_truth": 300}}})


def test_score_bag(tmp_path) -> None:
    make_bag(tmp_path / "bag")
    report = score_bag(tmp_path / "bag")
    rows = report["rows"]
    assert set(rows) == set(STATE_ROWS) and all(set(r) == set(ROW_KEYS) for r in rows.values())
    assert set(report["runtime"]) == set(RUNTIME_KEYS)
    # cycles at 10, 26, 42 ms: no contact; 74, 90, 106: onset (no contact 59 ms before);
    # 58 (first sample before the bag: unknown start), 122, 138: single; 154 .. 202:
    # trans_dual (fewer than 2 contacts 59 ms before); 218 .. 298: steady_dual.
    assert report["none"] == {"windows": 3, "false_detections": 0}
    assert rows["single"]["windows"] == 3 and rows["onset"]["windows"] == 3
    assert rows["trans_dual"]["windows"] == 4
    assert rows["steady_dual"]["windows"] == 6 and rows["all"]["windows"] == 16
    for name in ("single", "onset", "steady_dual"):
        assert math.isclose(rows[name]["m_rmse_cm"], 1.0, rel_tol=1e-4)
        assert math.isclose(rows[name]["c_rmse_cm"], 1.0, rel_tol=1e-4)
        assert rows[name]["accuracy_pct"] == 100.0 and rows[name]["qp_error"] == 0.5
    assert rows["trans_dual"]["accuracy_pct"] == 75.0  # n_c 1 at 170 ms
    assert rows["all"]["best_qp_error"] == 0.25 and rows["all"]["detected_pct"] == 100.0
    rt = report["runtime"]
    assert rt["latency_p50_ms"] == 9.0 and rt["deadline_misses"] == 2
    assert rt["cycles_published"] == 19 and rt["samples_published"] == 16
    assert report["topics"]["/contact_truth"] == {"published": 300, "recorded": 300, "lost": 0}
    assert report["topics"]["/joint_states"]["recorded"] == 0


def test_score_cli_reports_lost_messages(tmp_path, capsys) -> None:
    make_bag(tmp_path / "ok")
    out_json = tmp_path / "score.json"
    assert score_cli.run(argparse.Namespace(bag=str(tmp_path / "ok"), json=str(out_json),
                                            seed=0)) == 0
    text = capsys.readouterr().out
    for word in ("single", "trans_dual", "steady_dual", "onset", "M-RMSE", "C-RMSE",
                 "QP error", "accuracy", "p50", "p99", "deadline misses", "/contact_state"):
        assert word in text
    assert json.loads(out_json.read_text())["rows"]["single"]["windows"] == 3
    make_bag(tmp_path / "lost", lose_one=True)
    assert score_cli.run(argparse.Namespace(bag=str(tmp_path / "lost"), json=None,
                                            seed=0)) == 1
    assert "messages lost: {'/contact_state': 1}" in capsys.readouterr().err
    assert score_cli.run(argparse.Namespace(bag=str(tmp_path), json=None, seed=0)) == 1
    assert "not a rosbag2 folder" in capsys.readouterr().err
