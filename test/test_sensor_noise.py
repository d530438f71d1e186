"""The sensor noise is configuration: one definition outside the simulator, read by the
contact detector, the refinement and its QP weights; no estimator imports cdm_ros.sim."""

from __future__ import annotations

import ast
import logging
from pathlib import Path

import numpy as np
import pytest

from cdm_ros.runtime.contact_detection import DEFAULT_DETECTOR, ContactDetector
from cdm_ros.sensor_noise import DEFAULT_NOISE, SensorNoise

ROOT = Path(__file__).resolve().parents[1]
ESTIMATOR_PACKAGES = ("inference", "runtime", "qp", "estimation")
SIM_USERS = {
    "cdm_ros/sim/stream.py": "the simulated driver's stream: it runs the simulator",
    "cdm_ros/bench/qp.py": "`cdm bench`'s QP problems are drawn from simulated scenarios",
}
"""Modules under those packages that are the simulator's own tooling, not estimators."""
NOISY = SensorNoise(joint_torque_nm=0.2, base_force_n=0.5, base_torque_nm=0.025)
"""Twice the simulated Gen3's sigmas."""


def package_of(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])


def imported_modules(path: Path, package: str) -> set[str]:
    """Every module an `import` / `from ... import` of `path` (a module of `package`)
    names, as absolute names (`from cdm_ros import sim` gives cdm_ros.sim)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against the file's package
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return out


def imports_sim(path: Path, package: str | None = None) -> bool:
    return any(m == "cdm_ros.sim" or m.startswith("cdm_ros.sim.")
               for m in imported_modules(path, package or package_of(path)))


def test_no_estimator_imports_the_simulator() -> None:
    offenders = []
    for package in ESTIMATOR_PACKAGES:
        for path in sorted((ROOT / "cdm_ros" / package).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            if rel not in SIM_USERS and imports_sim(path):
                offenders.append(rel)
    assert not offenders, f"estimator modules importing cdm_ros.sim: {offenders}"
    # the exceptions are real (a stale entry would hide nothing, but say so)
    assert all(imports_sim(ROOT / rel) for rel in SIM_USERS)


def test_the_import_scan_sees_relative_and_package_imports(tmp_path) -> None:
    fake = tmp_path / "probe.py"  # parsed as a module of cdm_ros.runtime, never imported
    for text in ("from cdm_ros import sim\n", "from ..sim.sensors import SensorNoise\n",
                 "import cdm_ros.sim.simulator as s\n"):
        fake.write_text(text)
        assert imports_sim(fake, "cdm_ros.runtime"), text
    fake.write_text("from cdm_ros.sensor_noise import SensorNoise\nfrom . import window\n")
    assert not imports_sim(fake, "cdm_ros.runtime")


def test_the_simulator_draws_the_same_noise_the_estimators_assume() -> None:
    from cdm_ros.sim import sensors

    assert sensors.SensorNoise is SensorNoise and sensors.DEFAULT_NOISE is DEFAULT_NOISE
    assert (DEFAULT_NOISE.joint_torque_nm, DEFAULT_NOISE.base_force_n,
            DEFAULT_NOISE.base_torque_nm) == (0.1, 0.25, 0.0125)
    assert DEFAULT_DETECTOR == ContactDetector.from_noise(DEFAULT_NOISE)


def test_noise_sets_the_contact_thresholds() -> None:
    noisy = ContactDetector.from_noise(NOISY)
    assert noisy.force_threshold_n == pytest.approx(2 * DEFAULT_DETECTOR.force_threshold_n)
    assert noisy.torque_threshold_nm == pytest.approx(2 * DEFAULT_DETECTOR.torque_threshold_nm)
    # a wrench between the two thresholds is a contact for one, not for the other
    w = np.zeros(13)
    w[7] = 1.5 * DEFAULT_DETECTOR.force_threshold_n
    assert DEFAULT_DETECTOR.in_contact(w) and not noisy.in_contact(w)


def test_noise_sets_the_refinement_and_qp_weights() -> None:
    from cdm_ros.inference.refinement import Refinement

    refinement = Refinement(noise=NOISY)
    sigma = np.array([0.2] * 7 + [0.5] * 3 + [0.025] * 3)
    np.testing.assert_allclose(refinement.refiner.sigma, sigma)
    np.testing.assert_allclose(refinement.weights, 1 / sigma**2)
    default = Refinement(checker=refinement.checker)
    np.testing.assert_allclose(default.weights, 1 / DEFAULT_NOISE.sigma_wrench() ** 2)


class _Logger:
    def __init__(self) -> None:
        self.info = logging.getLogger("test").info


class _Node:
    """What make_engine needs of a node: its logger."""

    def get_logger(self) -> _Logger:
        return _Logger()


def test_cdm_node_engine_refines_with_its_noise() -> None:
    from cdm_ros.nodes.cdm_node import make_engine
    from cdm_ros.nodes.testing import find_models

    model_dir, why = find_models()
    if model_dir is None:
        pytest.skip(why)
    engine = make_engine(_Node(), model_dir, "sdf", 0, 64, 10, 1, True, (50, 20, 5), NOISY)
    np.testing.assert_allclose(engine.refinement.weights, 1 / NOISY.sigma_wrench() ** 2)
    np.testing.assert_allclose(engine.refinement.refiner.sigma, NOISY.sigma_wrench())


def test_per_joint_sigmas_reach_the_weights_and_the_noisiest_joint_sets_the_threshold() -> None:
    import numpy as np

    from cdm_ros.runtime.contact_detection import ContactDetector
    from cdm_ros.sensor_noise import SensorNoise

    per_joint = (0.05, 0.06, 0.07, 0.08, 0.09, 0.10, 0.30)
    noise = SensorNoise(per_joint, 0.25, 0.0125)
    np.testing.assert_array_equal(noise.sigma_wrench()[:7], per_joint)
    assert ContactDetector.from_noise(noise).torque_threshold_nm == pytest.approx(
        ContactDetector.from_noise(SensorNoise(0.30, 0.25, 0.0125)).torque_threshold_nm)


def test_a_scalar_sigma_draws_the_simulators_stream_unchanged() -> None:
    import numpy as np

    from cdm_ros.sensor_noise import SensorNoise

    tau, _ = SensorNoise(0.1).corrupt(np.zeros((5, 7)), np.zeros((5, 6)),
                                      np.random.default_rng(3))
    rng = np.random.default_rng(3)
    np.testing.assert_array_equal(tau, rng.normal(0.0, 0.1, (5, 7)))


def test_cdm_node_takes_seven_per_joint_sigmas_or_none() -> None:
    from cdm_ros.nodes.cdm_node import joint_noise
    from cdm_ros.nodes.common import StartupError

    assert joint_noise(0.1, [0.0] * 7) == 0.1
    assert joint_noise(0.1, [0.2] * 7) == (0.2,) * 7
    for bad in ([0.2] * 6, [0.2] * 6 + [0.0]):
        with pytest.raises(StartupError, match="7 values"):
            joint_noise(0.1, bad)


def test_a_double_array_parameter_is_checked_element_by_element() -> None:
    from cdm_ros.nodes.params import Param, ParameterError

    p = Param("bias", (0.0,) * 3, "A bias.", "N", -10.0, 10.0)
    assert p.kind == "double_array"
    assert p.check([1, 2.5, -3]) == [1.0, 2.5, -3.0]
    with pytest.raises(ParameterError, match="'bias' expects an array of doubles each in"):
        p.check([1.0, 20.0, 0.0])
    with pytest.raises(ParameterError):
        p.check(["a"])
