"""The input stall watchdog with explicit times (no sleeps): never received, fresh,
WARN after input_timeout_s, STALE after the stale timeout, back to OK, stalls counted
once each (also a short one between two reports); loss counters that grew as a WARN;
and how levels combine."""

from __future__ import annotations

import pytest

from cdm_ros.runtime.watchdog import OK, STALE, WARN, GrowthCheck, InputWatchdog, worst

Q, TAU, W = "/joint_states", "/external_joint_torque", "/external_base_wrench"


def watchdog(start_s: float = 100.0) -> InputWatchdog:
    return InputWatchdog((Q, TAU, W), timeout_s=0.1, stale_s=1.0, start_s=start_s)


def feed_all(wd: InputWatchdog, now_s: float, streams=(Q, TAU, W)) -> None:
    for s in streams:
        wd.feed(s, now_s)


def test_nothing_received_yet_is_not_ok() -> None:
    wd = watchdog(100.0)
    r = wd.report(100.0)  # at once: WARN, naming every input
    assert r.level == WARN and r.silent == (Q, TAU, W) and r.stalls == 0
    assert r.message.count("no input yet on") == 3 and Q in r.message
    assert wd.level_at(100.05) == WARN
    r = wd.report(101.5)  # still nothing after the stale timeout: STALE
    assert r.level == STALE and r.ages_s == {Q: None, TAU: None, W: None}
    feed_all(wd, 101.6, (Q, TAU))  # two of three: still not OK, naming the third
    r = wd.report(101.6)
    assert r.level == STALE and r.silent == (W,) and "no input yet on " + W in r.message
    assert r.stalls == 0  # never having received is not a stall


def test_stall_warn_then_stale_then_ok() -> None:
    wd = watchdog(0.0)
    for k in range(100):  # 1 kHz
        feed_all(wd, 0.5 + k * 1e-3)
    last = 0.5 + 99e-3
    r = wd.report(last + 0.05)
    assert r.level == OK and r.message == "" and r.silent == () and r.stalls == 0
    assert r.ages_s[Q] == pytest.approx(0.05)
    feed_all(wd, last + 0.06, (Q, TAU))  # the wrench goes silent at `last`
    assert wd.level_at(last + 0.1) == OK  # not longer than the timeout yet
    assert wd.level_at(last + 0.11) == WARN
    r = wd.report(last + 0.15)
    assert r.level == WARN and r.silent == (W,) and r.stalls == 1
    assert f"no input on {W} for 0.15 s" in r.message and Q not in r.message
    for k in range(1, 21):  # q and tau keep coming, every 50 ms
        feed_all(wd, last + 0.06 + k * 0.05, (Q, TAU))
    r = wd.report(last + 1.07)
    assert r.level == STALE and r.silent == (W,) and r.stalls == 1  # the same stall
    assert wd.level_at(last + 1.07) == STALE
    feed_all(wd, last + 1.1)  # data returns
    r = wd.report(last + 1.12)
    assert r.level == OK and r.stalls == 1 and r.message == ""


def test_a_stall_between_two_reports_is_counted_and_warned_once() -> None:
    wd = watchdog(0.0)
    feed_all(wd, 1.0)
    assert wd.report(1.01).level == OK
    feed_all(wd, 1.3)  # 0.3 s without anything, ended before the next report
    feed_all(wd, 1.31)
    r = wd.report(1.35)
    assert r.level == WARN and r.stalls == 3 and r.silent == ()  # one per stream
    assert "3 input stall(s) since the last report" in r.message
    r = wd.report(1.36)
    assert r.level == OK and r.stalls == 3  # reported once


def test_bad_timeouts_and_levels_combine() -> None:
    for timeout, stale in ((0.0, 1.0), (0.5, 0.2), (-1.0, 1.0)):
        with pytest.raises(ValueError):
            InputWatchdog((Q,), timeout, stale)
    assert worst([(OK, "ok"), (OK, "")]) == (OK, "ok")
    assert worst([(WARN, "rejected inputs"), (OK, "ok"), (STALE, "no input on x")]) == (
        STALE, "rejected inputs; no input on x")
    assert worst([]) == (OK, "ok")


def test_growth_of_loss_counters_is_a_warning_once() -> None:
    check = GrowthCheck({"stream_gaps": "stream gap", "unpaired_inputs": "unpaired input"})
    assert check.report({"stream_gaps": 0, "unpaired_inputs": 0}) == (OK, "")
    assert check.report({"stream_gaps": 2, "unpaired_inputs": 0}) == (
        WARN, "2 stream gap(s) since the last report")
    assert check.report({"stream_gaps": 2, "unpaired_inputs": 0}) == (OK, "")  # once
    assert check.report({"stream_gaps": 3, "unpaired_inputs": 12, "cycles": 5}) == (
        WARN, "1 stream gap(s), 12 unpaired input(s) since the last report")
    assert check.report({"stream_gaps": 3, "unpaired_inputs": 12}) == (OK, "")
