"""Score a recorded run (`cdm score BAG`): the paper's metrics per contact state.

For every cdm_node cycle in the bag (each /contact_markers message; stamp t = the
observation time) the truth comes from /contact_truth at the same stamp (the simulator
publishes it with every sample):
- truth state at t: "none" (no contact at t), "onset" (contact at t, none at the
  window's first sample t - 59 ms: the contact began inside the window, a kind of window
  a dataset holds only with `cdm dataset --onset-fraction`), "single" (one contact at
  t), "trans_dual" (two at t, fewer at the first sample) or "steady_dual" (two over the
  whole window), as the dataset labels windows (`dataset.segments.contact_state`);
- detected: cdm_node published an estimate (n_c >= 1 marker spheres) for this window
  (with estimate_onsets:=false cdm_node withholds it on onset windows: /contact_state 1,
  no spheres);
- classifier accuracy: among detected windows, predicted n_c == true number at t;
- M-RMSE and C-RMSE (cm): `cdm_ros.qp.scoring.sample_metrics` on the 64 samples of
  /contact_samples at t against the true points (C-RMSE with k = true n_c clusters),
  averaged over windows (C-RMSE over windows and contacts);
- QP error: qp_checker_node's /contact_score at t, status "clusters" (the k-means
  centres solved together, eq. (2)); "best_of_samples" in the JSON.
Runtime: inference latency p50/p99 and deadline misses from cdm_node's final counts (or
its last /diagnostics in the bag); topics: what each node published (its count file,
stored in the bag's metadata by the recorder) against what the bag holds.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cdm_ros.constants import CONTACT_STATES, SIM_DT, WINDOW_STEPS
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.pointcloud import unpack, unpack_xyz
from cdm_ros.runtime.stamps import stamp_to_ns

STATE_ROWS: tuple[str, ...] = (*CONTACT_STATES, "onset", "all")
"""Rows of the accuracy table (contact windows); "none" windows are reported apart."""
ROW_KEYS: tuple[str, ...] = ("windows", "detected_pct", "m_rmse_cm", "c_rmse_cm",
                             "qp_error", "best_qp_error", "accuracy_pct", "scored")
"""Columns of each row (JSON keys); NaN where nothing was measured."""
RUNTIME_KEYS: tuple[str, ...] = ("cycles_published", "cycle_rate_hz", "samples_published",
                                 "latency_p50_ms", "latency_p99_ms", "deadline_misses",
                                 "skipped_cycles")
WINDOW_SPAN_NS = round((WINDOW_STEPS - 1) * SIM_DT * 1e9)


@dataclass
class _Row:
    windows: int = 0
    detected: int = 0
    correct: int = 0
    m_rmse: list[float] = field(default_factory=list)
    c_rmse: list[float] = field(default_factory=list)
    qp_error: list[float] = field(default_factory=list)
    best_qp_error: list[float] = field(default_factory=list)

    def as_dict(self) -> dict[str, float]:
        def mean(v: list[float], scale: float = 1.0) -> float:
            return float(np.mean(v)) * scale if v else math.nan

        return {"windows": self.windows,
                "detected_pct": 100.0 * self.detected / self.windows if self.windows else math.nan,
                "m_rmse_cm": mean(self.m_rmse, 100.0), "c_rmse_cm": mean(self.c_rmse, 100.0),
                "qp_error": mean(self.qp_error), "best_qp_error": mean(self.best_qp_error),
                "accuracy_pct": 100.0 * self.correct / self.detected if self.detected
                else math.nan, "scored": len(self.qp_error)}


def truth_state(n_now: int, n_start: int | None) -> str:
    """Contact state of a window from the true contact counts at its last and first
    samples (None: first sample not in the bag, e.g. at the start of the recording)."""
    if n_now == 0:
        return "none"
    if n_start == 0:
        return "onset"
    if n_now == 1:
        return "single"
    return "steady_dual" if n_start is not None and n_start >= 2 else "trans_dual"


def _status_values(msg) -> dict[str, dict[str, str]]:
    return {s.name: {kv.key: kv.value for kv in s.values} for s in msg.status}


def _float(values: dict[str, str], key: str) -> float:
    try:
        return float(values[key])
    except (KeyError, ValueError):
        return math.nan


def load_run(bag: str | Path) -> dict[str, Any]:
    """Everything `score_run` needs from the bag (deserialised once)."""
    from cdm_ros.bag.reader import BagReader

    truth: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    samples: dict[int, np.ndarray] = {}
    markers: list[tuple[int, int, int]] = []  # (stamp, n spheres, receive time)
    scores: dict[int, dict[str, dict[str, str]]] = {}
    diagnostics: dict[str, dict[str, str]] = {}
    with BagReader(bag) as reader:
        counts, published = reader.counts, reader.published_counts()
        for m in reader.messages([T.CONTACT_TRUTH.name, T.CONTACT_SAMPLES.name,
                                  T.CONTACT_MARKERS.name, T.CONTACT_SCORE.name,
                                  T.DIAGNOSTICS.name]):
            msg = m.msg
            if m.topic == T.CONTACT_TRUTH.name:
                cols = unpack(msg)
                pts = np.stack([cols.get(k, np.zeros(0)) for k in "xyz"], axis=1)
                truth[stamp_to_ns(msg.header.stamp)] = (pts.astype(float), cols["link"])
            elif m.topic == T.CONTACT_SAMPLES.name:
                samples[stamp_to_ns(msg.header.stamp)] = unpack_xyz(msg)
            elif m.topic == T.CONTACT_MARKERS.name and msg.markers:
                spheres = sum(1 for mk in msg.markers if mk.type == 2 and mk.action == 0)
                markers.append((stamp_to_ns(msg.markers[0].header.stamp), spheres,
                                m.timestamp_ns))
            elif m.topic == T.CONTACT_SCORE.name:
                scores[stamp_to_ns(msg.header.stamp)] = _status_values(msg)
            elif m.topic == T.DIAGNOSTICS.name:
                for name, values in _status_values(msg).items():
                    diagnostics[name] = values
    return {"truth": truth, "samples": samples, "markers": markers, "scores": scores,
            "diagnostics": diagnostics, "counts": counts, "published": published}


def _topics_table(counts: dict[str, int], published: dict | None) -> dict[str, dict]:
    sent: dict[str, int] = defaultdict(int)
    if published:
        for node in published.values():
            for topic, n in node.get("published", {}).items():
                sent[topic] += int(n)
    out = {}
    for topic in sorted(set(counts) | set(sent)):
        rec = int(counts.get(topic, 0))
        pub = sent.get(topic) if published else None
        out[topic] = {"published": pub, "recorded": rec,
                      "lost": (pub - rec) if pub is not None else None}
    return out


def _runtime(run: dict[str, Any]) -> dict[str, float]:
    published = run["published"] or {}
    final = published.get(T.CDM_NODE, {}).get("final")
    if final is None:  # fall back to the last /diagnostics cdm_node published
        final = {k: _float(run["diagnostics"].get(T.CDM_NODE, {}), k)
                 for k in ("inference_latency.p50_ms", "inference_latency.p99_ms",
                           "deadline_misses", "skipped_cycles")}
    recv = np.array([r for _, _, r in run["markers"]], dtype=float)
    rate = ((len(recv) - 1) / ((recv[-1] - recv[0]) * 1e-9)
            if len(recv) > 1 and recv[-1] > recv[0] else math.nan)
    return {"cycles_published": len(run["markers"]), "cycle_rate_hz": rate,
            "samples_published": len(run["samples"]),
            "latency_p50_ms": float(final.get("inference_latency.p50_ms", math.nan)),
            "latency_p99_ms": float(final.get("inference_latency.p99_ms", math.nan)),
            "deadline_misses": float(final.get("deadline_misses", math.nan)),
            "skipped_cycles": float(final.get("skipped_cycles", math.nan))}


def score_run(run: dict[str, Any], seed: int = 0) -> dict[str, Any]:
    """The report (JSON-able): rows per state, "none" windows, runtime, topics."""
    from cdm_ros.qp.scoring import sample_metrics

    rows = {name: _Row() for name in STATE_ROWS}
    none = {"windows": 0, "false_detections": 0}
    no_truth = 0
    truth = run["truth"]
    for stamp, n_pred, _ in run["markers"]:
        if stamp not in truth:
            no_truth += 1
            continue
        points, _ = truth[stamp]
        start = truth.get(stamp - WINDOW_SPAN_NS)
        state = truth_state(len(points), None if start is None else len(start[0]))
        if state == "none":
            none["windows"] += 1
            none["false_detections"] += int(n_pred > 0)
            continue
        for row in (rows[state], rows["all"]):
            row.windows += 1
        if n_pred == 0:
            continue
        correct = int(n_pred == len(points))
        for row in (rows[state], rows["all"]):
            row.detected += 1
            row.correct += correct
        cloud = run["samples"].get(stamp)
        if cloud is not None and len(cloud) >= len(points):
            metrics = sample_metrics(cloud, points, seed=seed)
            for row in (rows[state], rows["all"]):
                row.m_rmse.append(metrics.m_rmse)
                row.c_rmse.extend(float(v) for v in metrics.c_rmse)
        score = run["scores"].get(stamp)
        if score is not None:
            for row in (rows[state], rows["all"]):
                row.qp_error.append(_float(score.get("clusters", {}), "qp_error"))
                row.best_qp_error.append(_float(score.get("best_of_samples", {}),
                                                "qp_error"))
    return {"rows": {k: r.as_dict() for k, r in rows.items()}, "none": none,
            "windows_without_truth": no_truth, "runtime": _runtime(run),
            "topics": _topics_table(run["counts"], run["published"])}


def score_bag(bag: str | Path, seed: int = 0) -> dict[str, Any]:
    return score_run(load_run(bag), seed)


def lost_messages(report: dict[str, Any]) -> dict[str, int]:
    """Topics with published > recorded (empty when nothing was lost or no counts)."""
    return {t: v["lost"] for t, v in report["topics"].items() if v["lost"]}


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.{digits}f}"
    return str(v)


def format_report(report: dict[str, Any]) -> str:
    """The human-readable table of a report."""
    lines = [f"{'contact state':<14}{'windows':>8}{'detected%':>10}{'M-RMSE cm':>10}"
             f"{'C-RMSE cm':>10}{'QP error':>9}{'best QP':>8}{'accuracy%':>10}"]
    for name in STATE_ROWS:
        r = report["rows"][name]
        lines.append(f"{name:<14}{r['windows']:>8}{_fmt(r['detected_pct'], 1):>10}"
                     f"{_fmt(r['m_rmse_cm']):>10}{_fmt(r['c_rmse_cm']):>10}"
                     f"{_fmt(r['qp_error']):>9}{_fmt(r['best_qp_error']):>8}"
                     f"{_fmt(r['accuracy_pct'], 1):>10}")
    none = report["none"]
    lines.append(f"no contact: {none['windows']} windows, {none['false_detections']} "
                 "detected as contact")
    rt = report["runtime"]
    lines.append(
        f"inference: {rt['cycles_published']} cycles published "
        f"({_fmt(rt['cycle_rate_hz'], 1)} Hz), {rt['samples_published']} sample clouds; "
        f"latency p50 {_fmt(rt['latency_p50_ms'], 1)} ms, p99 "
        f"{_fmt(rt['latency_p99_ms'], 1)} ms; deadline misses "
        f"{_fmt(rt['deadline_misses'], 0)}; skipped cycles {_fmt(rt['skipped_cycles'], 0)}")
    lines.append(f"{'topic':<26}{'published':>10}{'recorded':>10}{'lost':>6}")
    for topic, v in report["topics"].items():
        lines.append(f"{topic:<26}{_fmt(v['published']):>10}{v['recorded']:>10}"
                     f"{_fmt(v['lost']):>6}")
    return "\n".join(lines)
