"""Bags cut short: a truncated mcap is read as far as it goes (one warning with the count),
a missing metadata.yaml is recovered from the mcap, a half-written one is a one-line error
naming it; `cdm score` on each. The bad bags are made here: written with the project's
writer, then cut."""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from test_bag_score import make_bag

from cdm_ros.bag.mcap_stream import McapStream
from cdm_ros.bag.reader import BagError, BagReader, TruncatedBagWarning
from cdm_ros.bag.writer import BagWriter, jazzy_typestore
from cdm_ros.eval import score_cli
from cdm_ros.nodes.messages import JointStateBuilder
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.stamps import stamp_to_ns

N = 6000
"""/joint_states messages: about 1.9 MB, so the writer's 1 MiB chunks make two."""
T0 = 1_000_000_000


def joint_state_bytes() -> list[bytes]:
    js = JointStateBuilder()
    return [serialize_message(js.build(T0 + k * 1_000_000, np.full(7, k * 1e-3),
                                       np.zeros(7), np.zeros(7))) for k in range(N)]


def write_joint_states(path: Path) -> Path:
    """A closed bag of N /joint_states (stamps T0 + k ms, received at the same time)."""
    w = BagWriter(path, [T.JOINT_STATES])
    for k, data in enumerate(joint_state_bytes()):
        w.write(T.JOINT_STATES.name, T0 + k * 1_000_000, data)
    w.close()
    return next(path.glob("*.mcap"))


def cut(file: Path, fraction: float) -> None:
    with open(file, "r+b") as f:
        f.truncate(int(file.stat().st_size * fraction))


def read_stamps(path: Path) -> tuple[list[int], list[str]]:
    with pytest.warns(TruncatedBagWarning) as caught, BagReader(path) as reader:
        stamps = [stamp_to_ns(m.msg.header.stamp) for m in reader.messages()]
        assert reader.counts == {T.JOINT_STATES.name: len(stamps)}
        assert reader.types[T.JOINT_STATES.name] == "sensor_msgs/msg/JointState"
    return stamps, [str(w.message) for w in caught if w.category is TruncatedBagWarning]


@pytest.mark.parametrize("fraction", [2 / 3, 0.3])
def test_truncated_mcap_is_read_as_far_as_it_goes(tmp_path, fraction) -> None:
    """Cut in the second chunk (2/3) or in the first (0.3): every message written whole
    before the cut comes back, in order, and opening warns once with the count."""
    file = write_joint_states(tmp_path / "bag")
    cut(file, fraction)
    stamps, messages = read_stamps(tmp_path / "bag")
    recovered = len(stamps)
    assert stamps == [T0 + k * 1_000_000 for k in range(recovered)]  # a prefix, in order
    # about the share of the file kept (the index and summary at its end are lost too)
    assert 0.9 * fraction * N < recovered < min(N, 1.1 * fraction * N)
    assert len(messages) == 1
    assert f"recovered {recovered} of {N} messages" in messages[0]
    assert "bag.mcap is cut short" in messages[0] and "\n" not in messages[0]


def test_compressed_chunks_before_the_cut_are_recovered(tmp_path) -> None:
    """zstd chunks (what a compressing recorder writes): every whole chunk comes back,
    the cut one is lost."""
    bag = tmp_path / "zstd"
    writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    conn = writer.add_connection(T.JOINT_STATES.name, T.JOINT_STATES.msgtype,
                                 typestore=jazzy_typestore())
    rng = np.random.default_rng(0)  # random positions: the chunks stay large compressed
    js = JointStateBuilder()
    for k in range(N):
        writer.write(conn, T0 + k * 1_000_000, serialize_message(
            js.build(T0 + k * 1_000_000, rng.normal(size=7), rng.normal(size=7),
                     rng.normal(size=7))))
    writer.close()
    file = next(bag.glob("*.mcap"))
    whole = McapStream(file).scan()
    assert whole.complete and whole.messages == N
    cut(file, 0.9)
    stamps, messages = read_stamps(bag)
    assert 0 < len(stamps) < N and stamps == [T0 + k * 1_000_000 for k in range(len(stamps))]
    assert f"recovered {len(stamps)} of {N}" in messages[0]


def test_a_bag_without_metadata_is_read_from_its_mcap(tmp_path) -> None:
    write_joint_states(tmp_path / "bag")
    (tmp_path / "bag" / "metadata.yaml").unlink()
    stamps, messages = read_stamps(tmp_path / "bag")
    assert len(stamps) == N
    assert "metadata.yaml is missing" in messages[0] and f"recovered {N} messages" in messages[0]


def test_a_half_written_metadata_file_is_one_line_naming_it(tmp_path) -> None:
    write_joint_states(tmp_path / "bag")
    meta = tmp_path / "bag" / "metadata.yaml"
    text = meta.read_text()
    for keep, expected in ((len(text) // 2, "not valid YAML (half-written?)"),
                           (text.index("offered_qos_profiles") + 8, "half-written"),
                           (0, "incomplete rosbag2 metadata (half-written?)")):
        # a dangling quote makes it invalid YAML; the others parse but lack keys
        meta.write_text(text[:keep] + ('"' if keep == len(text) // 2 else ""))
        with pytest.raises(BagError) as err:
            BagReader(tmp_path / "bag")
        assert str(err.value).startswith(f"{meta}: ") and expected in str(err.value)
        assert "\n" not in str(err.value)


def test_unreadable_bags_are_bag_errors(tmp_path) -> None:
    with pytest.raises(BagError, match="no such folder"):
        BagReader(tmp_path / "nothing")
    with pytest.raises(BagError, match=r"metadata.yaml: missing \(not a rosbag2 folder\)"):
        BagReader(tmp_path)
    file = write_joint_states(tmp_path / "bag")
    file.write_bytes(b"not an mcap file at all")
    with pytest.raises(BagError, match=r"bag.mcap: not an MCAP file \(bad magic\)"), \
            BagReader(tmp_path / "bag"):
        pass
    file.unlink()
    with pytest.raises(BagError, match=r"bag.mcap: missing"), BagReader(tmp_path / "bag"):
        pass


def _score(bag: Path) -> int:
    return score_cli.run(argparse.Namespace(bag=str(bag), json=None, seed=0))


def test_cdm_score_on_a_truncated_bag(tmp_path, capsys) -> None:
    make_bag(tmp_path / "bag")
    cut(next((tmp_path / "bag").glob("*.mcap")), 2 / 3)
    status = _score(tmp_path / "bag")
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert lines[0].startswith(f"cdm score: warning: {tmp_path / 'bag'}: bag.mcap is cut "
                               "short") and " of 370 messages" in lines[0]
    assert "contact state" in out and "M-RMSE" in out  # scored on what it holds
    # the nodes published more than the cut bag holds: that is said, and it is status 1
    assert status == 1 and lines[1].startswith("cdm score: messages lost: ")
    assert len(lines) == 2


def test_cdm_score_errors_are_one_line_on_stderr(tmp_path, capsys) -> None:
    make_bag(tmp_path / "bag")
    shutil.copytree(tmp_path / "bag", tmp_path / "half")
    meta = tmp_path / "half" / "metadata.yaml"
    meta.write_text(meta.read_text()[:200])
    for bag, expected in ((tmp_path / "half", f"{meta}: "), (tmp_path, "not a rosbag2 folder")):
        assert _score(bag) == 1
        out, err = capsys.readouterr()
        assert out == "" and err.startswith("cdm score: error: ") and expected in err
        assert len(err.strip().splitlines()) == 1
    # the command itself, as a user runs it: no traceback either
    proc = subprocess.run([sys.executable, "-m", "cdm_ros.cli", "score", str(tmp_path / "half")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and proc.stdout == "" and "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"cdm score: error: {meta}: ")
