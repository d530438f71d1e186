"""The ONNX inference engine: shapes, determinism, Algorithm 2's history, bad model files."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from cdm_ros.constants import DDIM_STEPS, DDIM_TAIL, N_SAMPLES
from cdm_ros.dataset.generate import trajectory_rng
from cdm_ros.dataset.segments import TrajectoryGenerator
from cdm_ros.eval.experiments import TABLE3_ENDS, make_window
from cdm_ros.inference.engine import CDMEngine
from cdm_ros.inference.model_files import ModelFileError, default_model_dir
from cdm_ros.model.features import quat_to_rotation
from cdm_ros.robot.kinematics import Kinematics
from cdm_ros.robot.surface import robot_surface


@pytest.fixture(scope="module")
def model_dir():
    return default_model_dir()


@pytest.fixture(scope="module")
def windows():
    gen, kin = TrajectoryGenerator(), Kinematics()
    for j in range(20):  # a dual-contact trajectory: windows before and after 150 ms
        scenario, rec, w_hat = gen.simulate(trajectory_rng(1998, j))
        if len(scenario.contacts) == 2:
            second = scenario.contacts[1].start_step
            return [make_window(rec, w_hat, int(e), second, kin) for e in TABLE3_ENDS]
    pytest.fail("no dual-contact scenario drawn")


def test_step_returns_samples_centres_and_state(model_dir, windows):
    engine = CDMEngine(model_dir, seed=0)
    est = engine.step(windows[0].obs)
    assert est.samples_base.shape == (N_SAMPLES, 3)
    assert np.all(np.isfinite(est.samples_base))
    assert est.n_contacts in (1, 2) and 0.0 <= est.p_dual <= 1.0
    assert est.centers_base.shape == (est.n_contacts, 3)
    assert est.link_distance.shape == (N_SAMPLES, 7)
    # Samples are points near the arm (within its reach), in metres.
    assert np.linalg.norm(est.samples_base, axis=1).max() < 1.5


def test_same_seed_same_samples(model_dir, windows):
    a = CDMEngine(model_dir, seed=3).infer(windows[2].obs)
    b = CDMEngine(model_dir, seed=3).infer(windows[2].obs)
    c = CDMEngine(model_dir, seed=4).infer(windows[2].obs)
    assert np.array_equal(a.samples_base, b.samples_base)
    assert not np.array_equal(a.samples_base, c.samples_base)


def test_history_follows_algorithm_2(model_dir, windows):
    """Every step: a single-contact result becomes X_hat_Ts, a dual one leaves it as it
    was; reset goes back to N(0, I). The fixture's windows hold both kinds."""
    engine = CDMEngine(model_dir, seed=0)
    assert not engine.history.informed  # starts from N(0, I)
    assert not engine.step(windows[0].obs).history_used
    kinds = set()
    for w in windows:
        before = engine.history
        est = engine.step(w.obs)
        assert est.history_used == before.informed
        if est.n_contacts == 1:
            assert engine.history.informed
            assert np.allclose(engine.norm.denormalize_points(engine.history.points_norm),
                               est.samples_base, atol=1e-5)
        else:
            assert engine.history is before
        kinds.add(est.n_contacts)
    assert kinds == {1, 2}
    engine.reset_history()
    assert not engine.history.informed
    assert not engine.step(windows[1].obs).history_used


def test_set_history_puts_back_what_was_read(model_dir, windows):
    engine = CDMEngine(model_dir, seed=0)
    saved = engine.history
    for w in windows:
        engine.step(w.obs)
    engine.set_history(saved)
    assert engine.history is saved and not engine.history.informed


def test_a_sampler_named_in_the_model_card_is_the_one_used(model_dir, tmp_path):
    """DDIM or DDPM is a change of the card's `sampler` entry, not of the code."""
    import json

    from cdm_ros.diffusion import DDIMSampler, DDPMSampler

    assert type(CDMEngine(model_dir).sampler) is DDIMSampler
    other = tmp_path / "models"
    shutil.copytree(model_dir, other)
    card = json.loads((other / "model_card.json").read_text())
    card["sampler"].update(name="ddpm", eta=1.0)
    (other / "model_card.json").write_text(json.dumps(card))
    engine = CDMEngine(other)
    assert type(engine.sampler) is DDPMSampler and engine.sampler.eta == 1.0
    assert engine.sampler.tail == tuple(card["sampler"]["tail"])


def test_low_noise_tail_puts_the_shipped_models_samples_closer_to_the_surface(model_dir,
                                                                            windows):
    """The default sampler (constants.DDIM_TAIL after the paper's 10 uniform steps) against
    the paper's plain 10 steps, same seeds, on the fixture's windows: the exact mesh
    distance of the samples to their nearest link shrinks."""
    surface = robot_surface()

    def mean_distance_cm(tail: tuple[int, ...]) -> float:
        engine = CDMEngine(model_dir, seed=0, ddim_tail=tail)
        out = []
        for w in windows:
            est = engine.infer(w.obs)
            dist, _, _ = surface.signed_distance_base(
                est.samples_base, w.obs.link_pos, quat_to_rotation(w.obs.link_quat))
            out.append(np.abs(dist).min(axis=1).mean() * 100)
        return float(np.mean(out))

    assert len(CDMEngine(model_dir).sampler.timesteps()) == DDIM_STEPS + len(DDIM_TAIL)
    assert mean_distance_cm(DDIM_TAIL) < 0.75 * mean_distance_cm(())


def test_missing_model_file_is_named(model_dir, tmp_path):
    broken = tmp_path / "models"
    shutil.copytree(model_dir, broken)
    (broken / "denoiser.onnx").unlink()
    with pytest.raises(ModelFileError, match=r"denoiser\.onnx"):
        CDMEngine(broken)


def test_corrupt_model_file_is_named(model_dir, tmp_path):
    broken = tmp_path / "models"
    shutil.copytree(model_dir, broken)
    (broken / "sdf.onnx").write_bytes(b"not an onnx model")
    with pytest.raises(ModelFileError, match=r"sdf\.onnx"):
        CDMEngine(broken)
    (broken / "sdf.onnx").write_bytes((model_dir / "sdf.onnx").read_bytes())
    (broken / "normalization.json").write_text("{broken")
    with pytest.raises(ModelFileError, match=r"normalization\.json"):
        CDMEngine(broken)


def test_cuda_falls_back_to_the_cpu_with_a_reason_where_onnxruntime_has_no_cuda() -> None:
    import onnxruntime as ort

    from cdm_ros.inference.model_files import execution_providers

    assert execution_providers("cpu") == (["CPUExecutionProvider"], None)
    providers, note = execution_providers("cuda")
    if "CUDAExecutionProvider" in ort.get_available_providers():
        assert providers[0] == "CUDAExecutionProvider" and note is None
    else:
        assert providers == ["CPUExecutionProvider"]
        assert note.startswith("device cuda:") and "\n" not in note
    with pytest.raises(ValueError, match="cpu, cuda"):
        execution_providers("tpu")


def test_an_engine_asked_for_cuda_runs_and_says_where(model_dir) -> None:
    engine = CDMEngine(model_dir, device="cuda")
    assert engine.providers[-1] == "CPUExecutionProvider"
    assert (engine.device_note is None) == ("CUDAExecutionProvider" in engine.providers)
