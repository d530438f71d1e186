"""`cdm replay`: DOB, CDM and QP checker offline on a simulator bag; `cdm score` reads it."""

from __future__ import annotations

import pytest
from sim_bag import write_sim_bag

from cdm_ros import cli
from cdm_ros.bag.reader import BagReader
from cdm_ros.eval.score import lost_messages, score_bag
from cdm_ros.runtime import topics as T


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """One contact scenario between rests of 0.1 s (0.5 s at 1 kHz), with truth."""
    return write_sim_bag(tmp_path_factory.mktemp("replay") / "bag", scenarios=1,
                         pause_s=0.1)


def test_replay_writes_every_estimate_and_scores(bag, tmp_path, capsys) -> None:
    out = tmp_path / "replayed"
    assert cli.main(["replay", str(bag), "--out", str(out)]) == 0
    with BagReader(out) as reader:
        counts = reader.counts
    for topic in (T.JOINT_STATES, T.BASE_FT, T.CONTACT_TRUTH, T.EXTERNAL_JOINT_TORQUE,
                  T.EXTERNAL_BASE_WRENCH):
        assert counts[topic.name] == 500, topic.name
    assert counts[T.CONTACT_STATE.name] == counts[T.CONTACT_MARKERS.name] >= 25
    assert counts[T.CONTACT_SAMPLES.name] == counts[T.CONTACT_SCORE.name] > 5
    report = score_bag(out)
    assert lost_messages(report) == {}
    assert report["rows"]["all"]["windows"] > 5
    assert report["rows"]["all"]["detected_pct"] > 50
    assert report["rows"]["all"]["m_rmse_cm"] < 10.0


def test_replay_errors_are_one_line(bag, tmp_path, capsys) -> None:
    assert cli.main(["replay", str(bag), "--out", str(bag)]) == 1
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith(
        "exists (rosbag2 needs a new folder)")
    assert cli.main(["replay", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a rosbag2 folder" in err[0]
