"""composed_node (dob_node + cdm_node [+ qp_checker_node] in one process) from the
command line: its help lists every node's parameters, and a node that cannot start
stops the process with that node's one-line error, exit 1.

The composed pipeline running over DDS: test_integration_nodes.py (composition
dob_cdm_qp), where the clouds are checked to come from the published DOB estimates.
"""

from __future__ import annotations

import subprocess
import sys

MODULE = "cdm_ros.nodes.composed_node"


def test_help_lists_the_parameters_of_every_composed_node() -> None:
    out = subprocess.run([sys.executable, "-m", MODULE, "--help"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage: ") and "--qp-checker" in out.stdout
    for node, parameter in (("dob", "gain_joint"), ("cdm", "cycle_budget_s"),
                            ("qp_checker", "top_m")):
        assert f"Node name '{node}'" in out.stdout and f"  {parameter} (" in out.stdout


def test_a_node_that_cannot_start_stops_the_process_with_its_error(tmp_path) -> None:
    """cdm_node without model files: its error line, exit 1, no traceback; a typo in a
    flag is exit 2."""
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = subprocess.run([sys.executable, "-m", MODULE, "--qp-checker", "--ros-args", "-p",
                           f"model_dir:={empty}"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert f"composed_node: error: model files: {empty / 'model_card.json'}: missing" in \
        proc.stderr
    assert "Traceback" not in proc.stderr
    typo = subprocess.run([sys.executable, "-m", MODULE, "--qp-cheker"], capture_output=True,
                          text=True, timeout=60)
    assert typo.returncode == 2 and "unknown argument '--qp-cheker'" in typo.stderr


def test_composed_cdm_rejects_dob_estimates_beyond_bounds_and_recovers(tmp_path) -> None:
    """dob_node + cdm_node in one process fed a simulated contact's sensor streams over
    DDS: while the base F/T sensor reads 100 kN more (a fault), the DOB's estimates are
    beyond cdm_node's physical bounds and are rejected, counted (`out_of_bounds`), and
    no cloud is estimated from them; once the readings are good again, a full new
    window later, the clouds come back. Both nodes keep their own count files."""
    import json

    import numpy as np
    import pytest
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState, PointCloud2

    from cdm_ros.nodes.common import qos
    from cdm_ros.nodes.messages import JointStateBuilder, wrench_msg
    from cdm_ros.nodes.testing import Probe, find_models, stop_node
    from cdm_ros.runtime.stamps import stamp_to_ns
    from cdm_ros.sim.stream import SimStream

    model_dir, why_not = find_models()
    if model_dir is None:
        pytest.skip(why_not)
    ms, t0 = 1_000_000, 9_000_000_000
    good_a, bad, good_c = range(0, 120), range(120, 180), range(180, 300)
    seg = next(s for s in SimStream(seed=4, scenarios=1, pause_s=0.0).segments())
    counts = {n: tmp_path / f"{n}.json" for n in ("dob", "cdm")}
    params = tmp_path / "params.yaml"
    params.write_text(f"dob:\n  ros__parameters:\n    count_file: '{counts['dob']}'\n"
                      f"cdm:\n  ros__parameters:\n    count_file: '{counts['cdm']}'\n"
                      f"    model_dir: '{model_dir}'\n")
    log = tmp_path / "composed.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", MODULE, "--ros-args",
                                 "--params-file", str(params)], stdout=out,
                                stderr=subprocess.STDOUT)
    probe = Probe("composed_bad_dob_probe")
    try:
        node = probe.node
        pub_js = node.create_publisher(JointState, "/joint_states", qos(1000))
        pub_ft = node.create_publisher(WrenchStamped, "/base_ft", qos(1000))
        clouds, estimates = [], []
        node.create_subscription(PointCloud2, "/contact_samples", clouds.append, qos(100))
        node.create_subscription(WrenchStamped, "/external_base_wrench", estimates.append,
                                 qos(1000))
        assert probe.spin_until(lambda: pub_js.get_subscription_count()
                                and pub_ft.get_subscription_count()
                                and node.count_publishers("/contact_samples"), 60.0), \
            log.read_text()
        js = JointStateBuilder()
        for k in (*good_a, *bad, *good_c):
            stamp = t0 + k * ms
            pub_js.publish(js.build(stamp, seg.q[k], seg.qd[k], seg.tau_joint[k]))
            ft = np.array(seg.wrench_mount[k], dtype=float)
            if k in bad:
                ft[2] += 1e5
            pub_ft.publish(wrench_msg(stamp, ft))
            probe.spin_for(0.002)
        probe.spin_for(1.0)
        assert proc.poll() is None, "composed_node died:\n" + log.read_text()
    finally:
        status = stop_node(proc)
        probe.close()
    assert status == 0, log.read_text()
    stamps = [(stamp_to_ns(c.header.stamp) - t0) // ms for c in clouds]
    force = {(stamp_to_ns(e.header.stamp) - t0) // ms: np.linalg.norm(
        [e.wrench.force.x, e.wrench.force.y, e.wrench.force.z]) for e in estimates}
    beyond = sorted(k for k, f in force.items() if f > 1000.0)  # cdm's max_base_force_n
    assert beyond and set(beyond) <= set(bad) | set(good_c), beyond  # the fault, its decay
    assert any(s in good_a for s in stamps), (stamps, log.read_text())
    assert not [s for s in stamps if s in beyond or s in bad[1:]], stamps
    back = [s for s in stamps if s > beyond[-1]]
    assert back and min(back) >= beyond[-1] + 60, stamps  # a full window of good estimates
    cdm = json.loads(counts["cdm"].read_text())["final"]
    assert cdm["rejected.out_of_bounds"] >= len(beyond)
    dob = json.loads(counts["dob"].read_text())
    assert dob["published"]["/external_base_wrench"] == len(good_a) + len(bad) + len(good_c)
    assert "DOB estimates: dropped (out_of_bounds)" in log.read_text()
