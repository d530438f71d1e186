"""`cdm render`: a picture of one instant of a small simulator bag."""

from __future__ import annotations

import numpy as np
import pytest
from sim_bag import write_sim_bag

from cdm_ros import cli
from cdm_ros.eval.render import latest


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return write_sim_bag(tmp_path_factory.mktemp("render") / "bag", scenarios=1,
                         pause_s=0.05, made_up_estimates=True)


def test_render_draws_robot_samples_markers_and_truth(bag, tmp_path, capsys) -> None:
    out = tmp_path / "r.png"
    assert cli.main(["render", str(bag), "--out", str(out), "--at", "0.15"]) == 0
    line = capsys.readouterr().out
    assert "32 samples" in line and "1 markers" in line and "1 truth" in line
    import matplotlib.image

    image = matplotlib.image.imread(out)
    assert out.stat().st_size > 20_000 and image.shape[0] > 400 and image.shape[1] > 400
    rgb = image[..., :3].reshape(-1, 3)
    assert len(np.unique((rgb * 255).astype(np.uint8), axis=0)) > 200  # not blank


def test_render_errors_are_one_line(bag, tmp_path, capsys) -> None:
    assert cli.main(["render", str(bag), "--out", str(tmp_path / "r.png"),
                     "--at", "99"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("cdm render: --at 99 s is outside the recording")
    assert cli.main(["render", str(tmp_path / "none"), "--out", str(tmp_path / "r.png")]
                    ) == 1
    assert "not a rosbag2 folder" in capsys.readouterr().err


def test_latest() -> None:
    items = [(10, "a"), (20, "b")]
    assert latest(items, 5) is None and latest(items, 15)[1] == "a"
    assert latest(items, 25, within_ns=3) is None and latest(items, 21, 3)[1] == "b"
