"""cdm_node's /diagnostics over DDS when its inputs fail: what the level and message say.

One cdm_node process for the module (startup loads the models: seconds); each test
publishes rest samples (no contact, so no inference runs) with real rclpy publishers and
waits for the report that must follow. Nothing here depends on a rate or a latency: each
wait is for a report with a given content, with a generous bound, while the inputs keep
coming (or stay silent) as the test needs.

Needs exported models (skips, saying so, without any).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from cdm_ros.nodes.common import qos
from cdm_ros.nodes.messages import JointStateBuilder, wrench_msg
from cdm_ros.nodes.testing import Probe, find_models, start_node, stop_node
from cdm_ros.runtime import topics as T

MS = 1_000_000
Q_REST = np.array([0.0, 0.3, 0.0, 1.2, 0.0, 0.5, 0.0])
JS, TAU, W = (T.JOINT_STATES.name, T.EXTERNAL_JOINT_TORQUE.name,
              T.EXTERNAL_BASE_WRENCH.name)
ALL = (JS, TAU, W)
WAIT_S = 30.0
"""Bound of every wait (loaded 2-core machine); a wait ends as soon as its report came."""


def level(status: DiagnosticStatus) -> int:
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


class CdmUnderTest:
    """The node process, a probe publishing its inputs, and its /diagnostics reports."""

    def __init__(self, tmp_path) -> None:
        model_dir, why_not = find_models()
        if model_dir is None:
            pytest.skip(why_not)
        self.log = tmp_path / "cdm.log"
        self.proc = start_node("cdm_ros.nodes.cdm_node", self.log, {"model_dir": model_dir})
        self.probe = Probe("cdm_diagnostics_probe")
        node = self.probe.node
        self.pubs = {JS: node.create_publisher(JointState, JS, qos(1000)),
                     TAU: node.create_publisher(JointState, TAU, qos(1000)),
                     W: node.create_publisher(WrenchStamped, W, qos(1000))}
        self.reports: list[DiagnosticStatus] = []
        node.create_subscription(DiagnosticArray, T.DIAGNOSTICS.name, self._on_diag,
                                 qos(100))
        self.js, self.tau = JointStateBuilder(), JointStateBuilder()
        self.stamp = 20_000 * MS
        """The last stamp sent (ns)."""

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.reports.extend(s for s in msg.status if s.name == T.CDM_NODE)

    def text(self) -> str:
        return self.log.read_text()

    def send(self, streams=ALL, step_ns: int = MS, wrench=None, tau=None) -> None:
        """The next rest sample on `streams`, `step_ns` after the previous one."""
        self.stamp += step_ns
        stamp = self.stamp
        if JS in streams:
            self.pubs[JS].publish(self.js.build(stamp, Q_REST, np.zeros(7), np.zeros(7)))
        if TAU in streams:
            effort = np.zeros(7) if tau is None else tau
            self.pubs[TAU].publish(self.tau.build(stamp, effort=effort))
        if W in streams:
            self.pubs[W].publish(wrench_msg(stamp, np.zeros(6) if wrench is None else wrench))

    def pump_until(self, done: Callable[[DiagnosticStatus], bool], streams=ALL,
                   since: int | None = None) -> DiagnosticStatus:
        """Publish on `streams` (none: stay silent) until a report after index `since`
        (default: from now) satisfies `done`; that report."""
        start = len(self.reports) if since is None else since
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            if streams:
                self.send(streams)
            self.probe.executor.spin_once(timeout_sec=0.01)
            for status in self.reports[start:]:
                if done(status):
                    return status
            assert self.proc.poll() is None, "cdm_node died:\n" + self.text()
        raise AssertionError(f"no such report in {WAIT_S} s; last ones: "
                             f"{[(level(s), s.message) for s in self.reports[-3:]]}\n"
                             + self.text())

    def ok(self) -> DiagnosticStatus:
        """Good input on every topic until a report is OK."""
        return self.pump_until(lambda s: level(s) == 0)

    def close(self) -> int:
        status = stop_node(self.proc)
        self.probe.close()
        return status


@pytest.fixture(scope="module")
def cdm(tmp_path_factory):
    node = CdmUnderTest(tmp_path_factory.mktemp("cdm_diagnostics"))
    node.discovered = node.probe.spin_until(
        lambda: all(p.get_subscription_count() for p in node.pubs.values()), 60.0)
    # Before any input: the first report (kept for the test of it).
    node.first = node.pump_until(lambda s: True, streams=()) if node.discovered else None
    yield node
    assert node.close() == 0, node.text()


def test_no_input_yet_is_reported_not_ok(cdm) -> None:
    assert cdm.discovered, cdm.text()
    first = cdm.first
    assert level(first) in (1, 3), (level(first), first.message)  # WARN, STALE later
    for topic in ALL:
        assert f"no input yet on {topic}" in first.message, first.message
    assert values(first)["stalls"] == "0"
    assert values(first)[f"input_age_s{JS}"] == "nan"


def test_a_silent_input_goes_stale_naming_it_and_recovers(cdm) -> None:
    ok = cdm.ok()
    assert ok.message == "ok"
    stalls = int(values(ok)["stalls"])  # 0 unless this machine paused the test itself
    # /external_base_wrench goes silent; the others keep coming.
    stale = cdm.pump_until(lambda s: level(s) == 3, streams=(JS, TAU))
    assert f"no input on {W} for" in stale.message, stale.message
    assert f"no input on {JS}" not in stale.message
    assert f"no input on {TAU}" not in stale.message
    assert int(values(stale)["stalls"]) >= stalls + 1
    back = cdm.ok()  # it returns: OK again, the stall still counted
    assert int(values(back)["stalls"]) >= int(values(stale)["stalls"])


def counts(status: DiagnosticStatus, *keys: str) -> dict[str, int]:
    v = values(status)
    return {k: int(v.get(k, "0")) for k in keys}


def test_off_period_stamps_bounds_and_restarts_are_rejected_and_counted(cdm) -> None:
    """A wrench and a joint torque beyond the physical bounds (out_of_bounds), samples
    5 ms apart (each refused: spacing_long) and 0.1 ms apart (7 of every 8 dropped:
    spacing_short), then stamps jumping back 5 s (one source restart) are each counted
    and logged, and good data is fine again."""
    keys = ("rejected.spacing_long", "rejected.spacing_short", "rejected.out_of_bounds",
            "source_restarts", "stream_gaps")
    before = counts(cdm.ok(), *keys)
    cdm.send(wrench=np.array([0.0, 0.0, 5000.0, 0.0, 0.0, 0.0]))  # 5 kN
    cdm.send(tau=np.array([0.0, 0.0, 0.0, 0.0, 0.0, 300.0, 0.0]))  # joint_6: 52 N m actuator
    cdm.send()  # 3 ms after the last joined sample: spacing_long
    for _ in range(20):
        cdm.send(step_ns=5 * MS)
    for _ in range(17):  # all but the 8th and the 16th (0.8 ms after the last kept)
        cdm.send(step_ns=100_000)
    expected = {"rejected.spacing_long": 21, "rejected.spacing_short": 15,
                "rejected.out_of_bounds": 2}

    def reached(status: DiagnosticStatus, wanted: dict[str, int]) -> bool:
        now = counts(status, *wanted)
        return all(now[k] - before[k] >= n for k, n in wanted.items())

    # Nothing more until the node has taken all of it (the last sample sent is the last
    # spacing_short): a restart while another topic still has older samples queued would
    # be seen twice.
    report = cdm.pump_until(lambda s: reached(s, expected), streams=())
    after = counts(report, *keys)
    assert {k: after[k] - before[k] for k in expected} == expected
    assert after["stream_gaps"] == before["stream_gaps"]  # 5 ms is not a gap
    cdm.stamp -= 5_000 * MS  # the source restarts
    report = cdm.pump_until(lambda s: reached(s, {"source_restarts": 1}))
    assert counts(report, "source_restarts")["source_restarts"] == before["source_restarts"] + 1
    text = cdm.text()
    assert "joined inputs: dropped (spacing_long): joined samples 3.000 ms apart" in text
    assert "joined inputs: dropped (spacing_short): joined samples 0.100 ms apart" in text
    assert f"{W}: dropped (out_of_bounds): |F_ext| is 5000.0 N, above 1000 N" in text
    assert f"{TAU}: dropped (out_of_bounds): |tau_ext| of joint_6 is 300.0 N m" in text
    assert "stamps jumped back: source restarted" in text
    cdm.ok()  # and good data is fine again


def test_loss_since_the_last_report_is_a_warning(cdm) -> None:
    """Stream gaps and unpaired inputs make the next report WARN, saying how many; the
    report after that is OK again (the counters stay, the warning does not)."""
    before = counts(cdm.ok(), "stream_gaps", "unpaired_inputs")
    for _ in range(5):  # /joint_states whose partners never come
        cdm.send(streams=(JS,))
    cdm.stamp += 20 * MS  # 20 ms lost on every topic: a gap
    report = cdm.pump_until(
        lambda s: counts(s, "stream_gaps")["stream_gaps"] > before["stream_gaps"])
    after = counts(report, "stream_gaps", "unpaired_inputs")
    assert after == {"stream_gaps": before["stream_gaps"] + 1,
                     "unpaired_inputs": before["unpaired_inputs"] + 5}
    assert level(report) == 1, report.message
    assert "1 stream gap(s), 5 unpaired input(s) since the last report" in report.message
    ok = cdm.ok()
    assert counts(ok, "stream_gaps", "unpaired_inputs") == after
