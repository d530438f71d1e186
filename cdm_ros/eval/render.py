"""``cdm render``: one instant of a recording as a picture.

    cdm render BAG --out PNG [--at T]

Draws, in base_link (m), at the instant T (seconds after the recording's first header
stamp; default: the first /contact_samples cloud, else the middle of the recording):
- the Gen3's seven link shells at the recorded q (the /joint_states sample at or just
  before T), drawn as `cdm_ros.robot.figure.draw_links` draws them (its colours, shells
  from `cdm_ros.robot.surface`, poses from `cdm_ros.robot.kinematics`);
- the CDM samples (/contact_samples cloud at or before T, within `WITHIN_S`), small dots;
- the contact markers (/contact_markers spheres of that cycle), large circles;
- the truth (/contact_truth at T, simulator recordings): black crosses and the applied
  force as an arrow (1 cm per N / 2).
What the bag lacks is left out of the picture and named in its title. Bad input (no bag,
no /joint_states, T outside the recording) is one line on stderr, exit status 1.
"""

from __future__ import annotations

import argparse
import math
import sys
from bisect import bisect_right
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cdm_ros.runtime import topics as T

WITHIN_S = 0.1
"""Samples and markers older than this (s) before T are not drawn."""
FORCE_SCALE_M_PER_N = 0.005
"""Arrow length of a truth force (m per N)."""
MARKER_SIZE = 160
SAMPLE_COLOUR, MARKER_COLOUR, TRUTH_COLOUR = "#1f77b4", "#d62728", "black"


class RenderError(Exception):
    """One line for the user."""


@dataclass
class Recording:
    """Per topic: header stamps (ns, sorted) and what is drawn of each message."""

    joints: list[tuple[int, np.ndarray]] = field(default_factory=list)
    samples: list[tuple[int, np.ndarray]] = field(default_factory=list)
    markers: list[tuple[int, np.ndarray]] = field(default_factory=list)
    truth: list[tuple[int, np.ndarray, np.ndarray]] = field(default_factory=list)

    def sort(self) -> None:
        for items in (self.joints, self.samples, self.markers, self.truth):
            items.sort(key=lambda item: item[0])


def load(bag: str | Path) -> Recording:
    """q of every /joint_states, the clouds, the marker centres and the truth."""
    from cdm_ros.bag.reader import BagReader
    from cdm_ros.runtime.pointcloud import unpack, unpack_xyz
    from cdm_ros.runtime.stamps import stamp_to_ns
    from cdm_ros.runtime.validation import InputRejected, JointStateReader

    rec, joints = Recording(), JointStateReader()
    topics = [T.JOINT_STATES.name, T.CONTACT_SAMPLES.name, T.CONTACT_MARKERS.name,
              T.CONTACT_TRUTH.name]
    with BagReader(bag) as reader:
        for m in reader.messages(topics):
            msg = m.msg
            try:
                if m.topic == T.JOINT_STATES.name:
                    (q,) = joints.read(msg, ("position",))
                    rec.joints.append((stamp_to_ns(msg.header.stamp), q))
                elif m.topic == T.CONTACT_SAMPLES.name:
                    rec.samples.append((stamp_to_ns(msg.header.stamp), unpack_xyz(msg)))
                elif m.topic == T.CONTACT_MARKERS.name and msg.markers:
                    centres = np.array([[mk.pose.position.x, mk.pose.position.y,
                                         mk.pose.position.z] for mk in msg.markers
                                        if mk.type == 2 and mk.action == 0]).reshape(-1, 3)
                    rec.markers.append((stamp_to_ns(msg.markers[0].header.stamp), centres))
                elif m.topic == T.CONTACT_TRUTH.name:
                    cols = unpack(msg)
                    pts = np.stack([cols[k] for k in "xyz"], axis=1).astype(float)
                    forces = (np.stack([cols[k] for k in ("fx", "fy", "fz")], axis=1)
                              .astype(float) if "fx" in cols else np.zeros_like(pts))
                    rec.truth.append((stamp_to_ns(msg.header.stamp), pts, forces))
            except (InputRejected, KeyError) as err:
                raise RenderError(f"{bag}: a {m.topic} message cannot be read ({err})"
                                  ) from None
    rec.sort()
    if not rec.joints:
        raise RenderError(f"{bag}: no /joint_states messages (nothing to draw the robot at)")
    return rec


def latest(items: list[tuple], stamp_ns: int, within_ns: int | None = None):
    """The item with the largest stamp <= stamp_ns (None: none, or older than within)."""
    i = bisect_right([it[0] for it in items], stamp_ns) - 1
    if i < 0 or (within_ns is not None and stamp_ns - items[i][0] > within_ns):
        return None
    return items[i]


def instant_ns(rec: Recording, at_s: float | None) -> int:
    """The stamp drawn: --at seconds after the first joint state, or the default."""
    t0, t1 = rec.joints[0][0], rec.joints[-1][0]
    if at_s is None:
        return rec.samples[0][0] if rec.samples else (t0 + t1) // 2
    stamp = t0 + round(at_s * 1e9)
    if not math.isfinite(at_s) or stamp < t0 or stamp > t1:
        raise RenderError(f"--at {at_s:g} s is outside the recording (0 to "
                          f"{(t1 - t0) / 1e9:.3f} s)")
    return stamp


def render(rec: Recording, stamp_ns: int, out: str | Path, title: str = "") -> dict:
    """Draw the instant stamp_ns into the PNG `out`; returns what was drawn (counts)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cdm_ros.robot.figure import add_link_shells, set_cube_limits

    within = round(WITHIN_S * 1e9)
    q = latest(rec.joints, stamp_ns)[1]
    samples = latest(rec.samples, stamp_ns, within)
    markers = latest(rec.markers, stamp_ns, within)
    truth = latest(rec.truth, stamp_ns, within)
    fig = plt.figure(figsize=(8, 8))
    ax = fig.add_subplot(projection="3d")
    pos = add_link_shells(ax, q, alpha=0.35)
    drawn = {"samples": 0, "markers": 0, "truth": 0}
    if samples is not None and len(samples[1]):
        s = samples[1]
        ax.scatter(s[:, 0], s[:, 1], s[:, 2], s=6, c=SAMPLE_COLOUR, depthshade=False,
                   label=f"CDM samples ({len(s)})")
        drawn["samples"] = len(s)
    if markers is not None and len(markers[1]):
        c = markers[1]
        ax.scatter(c[:, 0], c[:, 1], c[:, 2], s=MARKER_SIZE, facecolors="none",
                   edgecolors=MARKER_COLOUR, linewidths=2, depthshade=False,
                   label=f"contact markers ({len(c)})")
        drawn["markers"] = len(c)
    if truth is not None and len(truth[1]):
        p, f = truth[1], truth[2]
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=80, marker="x", c=TRUTH_COLOUR,
                   depthshade=False, label=f"truth ({len(p)})")
        a = f * FORCE_SCALE_M_PER_N
        ax.quiver(p[:, 0] - a[:, 0], p[:, 1] - a[:, 1], p[:, 2] - a[:, 2],
                  a[:, 0], a[:, 1], a[:, 2], color=TRUTH_COLOUR, linewidth=1.5)
        drawn["truth"] = len(p)
    set_cube_limits(ax, pos)
    ax.view_init(elev=20, azim=-60)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    missing = [k for k, n in drawn.items() if n == 0]
    ax.set_title(title + (f"\n(none here: {', '.join(missing)})" if missing else ""),
                 fontsize=10)
    if len(missing) < 3:
        ax.legend(loc="upper left")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return drawn


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 folder (needs /joint_states)")
    parser.add_argument("--out", required=True, help="PNG to write")
    parser.add_argument("--at", type=float, default=None,
                        help="seconds after the first /joint_states stamp (default: the "
                             "first /contact_samples cloud, else the middle)")


def run(args: argparse.Namespace) -> int:
    from cdm_ros.bag.reader import BagError, truncation_reported

    try:
        with truncation_reported("cdm render"):
            print(f"cdm render: reading {args.bag}", file=sys.stderr)
            rec = load(args.bag)
        stamp = instant_ns(rec, args.at)
    except (BagError, RenderError) as err:
        print(f"cdm render: {err}", file=sys.stderr)
        return 1
    t = (stamp - rec.joints[0][0]) / 1e9
    print(f"cdm render: drawing t = {t:.3f} s", file=sys.stderr)
    try:
        drawn = render(rec, stamp, args.out, f"{Path(args.bag).name} at t = {t:.3f} s")
    except OSError as err:
        print(f"cdm render: cannot write {args.out}: {err}", file=sys.stderr)
        return 1
    print(f"{args.out}: t = {t:.3f} s, {drawn['samples']} samples, {drawn['markers']} "
          f"markers, {drawn['truth']} truth contacts")
    return 0
