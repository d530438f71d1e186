"""dob_node killed mid-run and restarted, the other nodes and the recorder running.

Real processes over DDS on localhost (the simulator at real-time factor 0.25, refinement
off): dob_node is killed (SIGKILL) once cdm_node has published, started again 2 s
later, and the run goes on until cdm_node has estimated again from the returned data.
What must hold, read from the recorded bag:
- cdm_node reports the stall: a /diagnostics status of cdm, WARN or STALE, naming the
  DOB's outputs, received while dob_node is down (the watchdog's WARN comes after
  `input_timeout_s`, 0.1 s, and is published at once, not at the next 1 Hz report;
  0.5 s after the kill on a loaded machine);
- it publishes again once the data is back, from a full window of the new data: the gap
  emptied its window (it logs the stamp it starts again from, after the last sample
  before the kill) and its first marker after the return is stamped at least 59 samples
  after that stamp: no window mixes the data from before the kill with the data after it;
- every node exits cleanly at the end, the restarted dob_node too.
No rate or delay is asserted.
"""

from __future__ import annotations

import re
import signal
import time

import pytest

from cdm_ros.bag.reader import BagReader
from cdm_ros.constants import WINDOW_STEPS
from cdm_ros.demo import Pipeline, PipelineConfig
from cdm_ros.nodes.testing import find_models
from cdm_ros.runtime import topics as T
from cdm_ros.runtime.stamps import stamp_to_ns

RTF = 0.25
KILLED_FOR_S = 2.0
RESTART_TIMEOUT_S = 120.0
SAMPLE_NS = 1_000_000


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder, why_not = find_models()
    if folder is None:
        pytest.skip(why_not)
    bag = tmp_path_factory.mktemp("faults") / "bag"
    cfg = PipelineConfig(bag=bag, seed=4, real_time_factor=RTF, scenarios=0, pause_s=0.2,
                         model_dir=folder, startup_timeout_s=90.0, refine=False)
    pipeline = Pipeline(cfg)
    try:
        pipeline.start()
        # ~1 s of estimates, not the default 10 (0.16 s): the recorder's subscription may
        # match later than the probe's, and the test below reads the bag for them.
        pipeline.wait_for_estimates(count=60)
        killed_ns = time.time_ns()
        pipeline.process("dob").proc.send_signal(signal.SIGKILL)
        pipeline.process("dob").proc.wait(timeout=10)
        time.sleep(KILLED_FOR_S)
        restarted_ns = time.time_ns()
        pipeline.process("dob").start(pipeline.env)
        # However long the restarted dob_node takes to come up (seconds on a slow
        # machine): until cdm_node has started its window again and estimated from it.
        wait_for_window_restart(pipeline, timeout_s=RESTART_TIMEOUT_S)
        pipeline.wait_for_estimates(count=30, timeout_s=RESTART_TIMEOUT_S)
        status = pipeline.stop()
    except BaseException:
        pipeline.kill_all()
        raise
    return bag, pipeline, status, killed_ns, restarted_ns


def wait_for_window_restart(pipeline, timeout_s: float) -> None:
    """Block until cdm_node logs that its window starts again (RuntimeError after
    timeout_s): the estimates that follow are from the returned data only."""
    deadline = time.monotonic() + timeout_s
    while not window_restart_stamps(pipeline):
        if time.monotonic() > deadline:
            raise RuntimeError("cdm_node did not start its window again\n"
                               + pipeline.logs(30))
        time.sleep(0.2)


def cdm_statuses(bag):
    with BagReader(bag) as reader:
        for m in reader.messages([T.DIAGNOSTICS.name]):
            for s in m.msg.status:
                if s.name == T.CDM_NODE:
                    yield m.timestamp_ns, s


def test_cdm_reports_the_stall_naming_the_silent_input(run) -> None:
    bag, pipeline, _, killed_ns, restarted_ns = run
    with BagReader(bag) as reader:  # cdm_node estimated before the kill: data had flowed
        assert any(m.timestamp_ns < killed_ns
                   for m in reader.messages([T.CONTACT_STATE.name]))
    statuses = list(cdm_statuses(bag))
    reports = [(t, s) for t, s in statuses
               if killed_ns <= t <= restarted_ns and s.level in (1, 3)
               and T.EXTERNAL_JOINT_TORQUE.name in s.message]
    # Reported while the DOB is down (0.5 s after the kill on a loaded machine; how soon
    # depends on the CPU, so it is a figure, not asserted).
    assert reports, pipeline.logs(30)


def window_restart_stamps(pipeline) -> list[int]:
    """The stamps (ns) cdm_node says its window started again from after a gap (its log)."""
    return [int(m) for m in re.findall(r"before stamp (\d+) ns: the window starts again",
                                       pipeline.process("cdm").log.read_text())]


def test_cdm_publishes_again_from_a_full_window_of_the_returned_data(run) -> None:
    bag, pipeline, _, _, restarted_ns = run
    with BagReader(bag) as reader:
        before = max(stamp_to_ns(m.msg.header.stamp)
                     for m in reader.messages([T.EXTERNAL_JOINT_TORQUE.name])
                     if m.timestamp_ns < restarted_ns)
        states = sorted(m.timestamp_ns for m in reader.messages([T.CONTACT_STATE.name])
                        if m.timestamp_ns >= restarted_ns)
        markers = sorted(stamp_to_ns(m.msg.markers[0].header.stamp)
                         for m in reader.messages([T.CONTACT_MARKERS.name])
                         if m.timestamp_ns >= restarted_ns and m.msg.markers)
    assert states, pipeline.logs(30)
    first = min(stamp for stamp in markers if stamp > before)
    # The window started again after the kill, from a sample of the new data: the first
    # such sample cdm_node took (the recorder may have matched the new publisher later,
    # so its first recorded sample is not that one).
    restarts = [s for s in window_restart_stamps(pipeline) if before < s <= first]
    assert restarts, pipeline.logs(30)
    # From a full window of the new data, none of the old: its last sample is at least
    # 59 samples after the window started again. How soon after that the cycle runs
    # depends on the CPU (one window + one cycle, 65 ms of sensor time, on an idle
    # machine; 222 ms with the test suite beside it): a benchmark figure, not asserted.
    assert first - max(restarts) >= (WINDOW_STEPS - 1) * SAMPLE_NS, (first - max(restarts)) / 1e6


def test_every_node_exits_cleanly_the_restarted_dob_too(run) -> None:
    _, pipeline, status, _, _ = run
    assert all(code == 0 for code in status.values()), (status, pipeline.logs(30))
