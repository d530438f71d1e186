"""Noise schedules, the samplers and the sampling loop (cdm_ros/diffusion.py): NumPy only."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from cdm_ros.constants import DDIM_STEPS, DDIM_TAIL, DIFFUSION_STEPS
from cdm_ros.diffusion import (
    DEFAULT_SCHEDULE,
    PAPER_BETA_RANGE,
    DDIMSampler,
    DDPMSampler,
    NoiseSchedule,
    sample,
    sampler_from_config,
)

SCHEDULES = {"linear": NoiseSchedule.linear, "cosine": NoiseSchedule.cosine}


@pytest.fixture(params=sorted(SCHEDULES))
def schedule(request: pytest.FixtureRequest) -> NoiseSchedule:
    return SCHEDULES[request.param]()


def test_paper_linear_schedule() -> None:
    s = NoiseSchedule.linear()
    assert s.steps == DIFFUSION_STEPS
    assert s.betas[0] == 0.0 and s.alphas_cumprod[0] == 1.0
    assert s.betas[1] == pytest.approx(PAPER_BETA_RANGE[0])
    assert s.betas[-1] == pytest.approx(PAPER_BETA_RANGE[1])
    # The paper's schedule never reaches white noise: alpha_bar_K ~ exp(-sum beta) ~ 0.61
    assert s.alphas_cumprod[-1] == pytest.approx(np.exp(-s.betas.sum()), rel=1e-3)
    assert 0.55 < s.alphas_cumprod[-1] < 0.65


def test_cosine_schedule_ends_in_white_noise() -> None:
    s = NoiseSchedule.cosine()
    assert s.alphas_cumprod[-1] < 1e-6
    assert np.all(s.betas[1:] <= 0.999)
    t = 0.5  # alpha_bar(t) = cos^2(pi/2 (t + s)/(1 + s)) at the midpoint
    expected = np.cos((t + 0.008) / 1.008 * np.pi / 2) ** 2 / np.cos(0.008 / 1.008 * np.pi / 2) ** 2
    assert s.alphas_cumprod[500] == pytest.approx(expected, rel=1e-6)


def test_schedules_are_monotone_and_round_trip(schedule: NoiseSchedule) -> None:
    abar = schedule.alphas_cumprod
    assert abar.shape == (schedule.steps + 1,)
    assert np.all(np.diff(abar) < 0)
    again = NoiseSchedule.from_config(schedule.config())
    np.testing.assert_array_equal(again.betas, schedule.betas)
    assert schedule.config()["alpha_bar_K"] == pytest.approx(abar[-1])
    assert DEFAULT_SCHEDULE in SCHEDULES


def test_add_noise_statistics(schedule: NoiseSchedule) -> None:
    """x^[k] ~ N(sqrt(abar_k) x0, (1 - abar_k) I): check mean and variance per k."""
    rng = np.random.default_rng(0)
    n = 200_000
    x0 = np.broadcast_to(np.array([1.5, -0.5, 2.0]), (n, 3))
    for k in (1, 100, 500, schedule.steps):
        eps = rng.standard_normal((n, 3))
        x = schedule.add_noise(x0, eps, np.full(n, k))
        abar = schedule.alphas_cumprod[k]
        np.testing.assert_allclose(x.mean(0), np.sqrt(abar) * x0[0], atol=0.01)
        np.testing.assert_allclose(x.var(0), 1 - abar, atol=0.01, rtol=0.02)
    # a scalar k gives the same as a per-sample k
    eps = rng.standard_normal((4, 3))
    np.testing.assert_array_equal(schedule.add_noise(x0[:4], eps, 7),
                                  schedule.add_noise(x0[:4], eps, np.full(4, 7)))


def test_add_noise_keeps_float32(schedule: NoiseSchedule) -> None:
    x0 = np.ones((2, 5, 3), np.float32)
    assert schedule.add_noise(x0, x0, np.array([3, 900])).dtype == np.float32
    assert schedule.add_noise(x0, x0, 3).dtype == np.float32


def test_add_noise_on_torch_tensors(schedule: NoiseSchedule) -> None:
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(1)
    x0, eps = rng.standard_normal((2, 3, 4, 3)).astype(np.float32)
    k = np.array([1, 250, 999])
    ref = schedule.add_noise(x0, eps, k)
    got = schedule.add_noise(torch.from_numpy(x0), torch.from_numpy(eps), torch.from_numpy(k))
    assert isinstance(got, torch.Tensor) and got.dtype == torch.float32
    np.testing.assert_allclose(got.numpy(), ref, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("n_steps", [1, 3, DDIM_STEPS, 50, DIFFUSION_STEPS])
def test_timesteps_descend_within_range(n_steps: int) -> None:
    sampler = DDIMSampler(NoiseSchedule.linear(), n_steps)
    ks = sampler.timesteps()
    assert ks.shape == (n_steps,) and ks.dtype == np.int64
    assert ks[0] == DIFFUSION_STEPS  # starts where x^[K] ~ N(0, I) is drawn
    assert np.all(np.diff(ks) < 0)
    assert ks.min() >= 1 and ks.max() <= DIFFUSION_STEPS
    pairs = sampler.step_pairs()
    assert pairs[-1][1] == 0
    assert all(k_prev < k for k, k_prev in pairs)
    assert [k for k, _ in pairs] == ks.tolist()


def test_paper_ddim_timesteps() -> None:
    ks = DDIMSampler(NoiseSchedule.linear(), DDIM_STEPS).timesteps()
    assert ks.tolist() == [1000, 900, 800, 700, 600, 500, 400, 300, 200, 100]


def test_tail_steps_follow_the_uniform_ones() -> None:
    sampler = DDIMSampler(NoiseSchedule.cosine(), DDIM_STEPS, tail=DDIM_TAIL)
    ks = sampler.timesteps().tolist()
    assert ks[:DDIM_STEPS] == [1000, 900, 800, 700, 600, 500, 400, 300, 200, 100]
    assert ks[DDIM_STEPS:] == list(DDIM_TAIL)
    assert [k for k, _ in sampler.step_pairs()] == ks and sampler.step_pairs()[-1] == (ks[-1], 0)


@pytest.mark.parametrize("tail", [(100,), (50, 50), (20, 50), (0,), (-5,)])
def test_tail_outside_the_low_noise_range_is_refused(tail: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match="tail"):
        DDIMSampler(NoiseSchedule.cosine(), DDIM_STEPS, tail=tail)


@pytest.mark.parametrize("tail", [(), DDIM_TAIL])
def test_ddim_with_tail_and_oracle_eps_recovers_x0(tail: tuple[int, ...]) -> None:
    schedule = NoiseSchedule.cosine()
    rng = np.random.default_rng(3)
    x0 = rng.uniform(-3, 3, (4, 64, 3))
    sampler = DDIMSampler(schedule, DDIM_STEPS, clip_sample=None, tail=tail)
    x = rng.standard_normal(x0.shape)
    for k, k_prev in sampler.step_pairs():
        abar = schedule.alphas_cumprod[k]
        x = sampler.step((x - np.sqrt(abar) * x0) / np.sqrt(1 - abar), k, x, k_prev)
    np.testing.assert_allclose(x, x0, atol=1e-6)


@pytest.mark.parametrize("clip", [None, 5.0])
def test_ddim_with_oracle_eps_recovers_x0(schedule: NoiseSchedule, clip: float | None) -> None:
    """With the exact eps of a known x0 every DDIM step is exact, so 10 steps return x0."""
    rng = np.random.default_rng(2)
    x0 = rng.uniform(-3, 3, (8, 64, 3))
    sampler = DDIMSampler(schedule, DDIM_STEPS, clip_sample=clip)
    x = rng.standard_normal(x0.shape)  # x^[K]: any start, the oracle explains it
    for k, k_prev in sampler.step_pairs():
        abar = schedule.alphas_cumprod[k]
        oracle = (x - np.sqrt(abar) * x0) / np.sqrt(1 - abar)
        np.testing.assert_allclose(sampler.predict_x0(oracle, k, x), x0, atol=1e-6)
        x = sampler.step(oracle, k, x, k_prev)
    np.testing.assert_allclose(x, x0, atol=1e-6)


def test_clip_sample_bounds_the_x0_estimate() -> None:
    schedule = NoiseSchedule.cosine()
    sampler = DDIMSampler(schedule, DDIM_STEPS, clip_sample=5.0)
    x = np.zeros((1, 4, 3))
    wrong_eps = np.full_like(x, 0.01)  # tiny eps error at k = K: x0_hat = -0.01 / 5e-5
    unclipped = DDIMSampler(schedule, clip_sample=None)
    assert np.abs(unclipped.predict_x0(wrong_eps, 1000, x)).max() > 100
    assert np.abs(sampler.predict_x0(wrong_eps, 1000, x)).max() == 5.0
    assert np.all(np.isfinite(sampler.step(wrong_eps, 1000, x, 900)))


def test_step_rejects_bad_step_pairs() -> None:
    sampler = DDIMSampler(NoiseSchedule.linear())
    x = np.zeros((1, 3))
    with pytest.raises(ValueError):
        sampler.step(x, 100, x, 100)
    with pytest.raises(ValueError):
        sampler.step(x, 1001, x, 0)
    with pytest.raises(ValueError):
        DDIMSampler(NoiseSchedule.linear(), 0)


def test_diffusion_does_not_import_torch() -> None:
    code = "import sys, cdm_ros.diffusion; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_sampler_config_round_trips_through_the_model_card_entry() -> None:
    schedule = NoiseSchedule.cosine()
    for sampler in (DDIMSampler(schedule, DDIM_STEPS, tail=DDIM_TAIL),
                    DDPMSampler(schedule, 20, clip_sample=None)):
        again = sampler_from_config(schedule, sampler.config())
        assert type(again) is type(sampler) and again.config() == sampler.config()
    overridden = sampler_from_config(schedule, DDIMSampler(schedule, tail=DDIM_TAIL).config(),
                                     n_steps=5, tail=())
    assert list(overridden.timesteps()) == [1000, 800, 600, 400, 200]
    with pytest.raises(ValueError, match="unknown sampler 'euler'"):
        sampler_from_config(schedule, {"name": "euler"})


def _oracle(schedule: NoiseSchedule, x0: np.ndarray):
    """eps_at for data that is the single point x0: the exact noise in x_k."""
    def eps_at(x: np.ndarray, k: int) -> np.ndarray:
        a, s = schedule.signal_noise(k, like=x)
        return (x - a * x0) / s
    return eps_at


def test_sample_with_the_exact_noise_recovers_the_data_for_ddim_and_ddpm() -> None:
    schedule = NoiseSchedule.cosine()
    x0 = np.array([0.3, -1.2, 0.7])
    rng = np.random.default_rng(0)
    for sampler in (DDIMSampler(schedule, DDIM_STEPS, clip_sample=None, tail=DDIM_TAIL),
                    DDPMSampler(schedule, DDIM_STEPS, clip_sample=None)):
        x = sample(sampler, rng.standard_normal((64, 3)), _oracle(schedule, x0), rng)
        assert np.allclose(x, x0, atol=1e-6)


def test_ddpm_step_adds_the_posterior_noise_and_keeps_the_marginal() -> None:
    """With the exact eps, x^[k_prev] of a DDPM step is distributed as q(x^[k_prev] | x0):
    mean sqrt(abar_prev) x0, std sqrt(1 - abar_prev); DDIM's is the same mean, no draw."""
    schedule = NoiseSchedule.cosine()
    x0 = np.full((20000, 1), 0.5)
    k, k_prev = 600, 300
    rng = np.random.default_rng(1)
    a, s = schedule.signal_noise(k, like=x0)
    x_k = a * x0 + s * rng.standard_normal(x0.shape)
    eps = _oracle(schedule, x0)(x_k, k)
    ddpm = DDPMSampler(schedule, clip_sample=None)
    assert ddpm.sigma(k, k_prev) > 0.0 and ddpm.sigma(k, 0) == 0.0
    with pytest.raises(ValueError, match="needs an rng"):
        ddpm.step(eps, k, x_k, k_prev)
    out = ddpm.step(eps, k, x_k, k_prev, rng)
    a_prev, s_prev = schedule.signal_noise(k_prev, like=x0)
    assert abs(out.mean() - a_prev * 0.5) < 0.02 and abs(out.std() - s_prev) < 0.02
    ddim = DDIMSampler(schedule, clip_sample=None)
    assert np.allclose(ddim.step(eps, k, x_k, k_prev), a_prev * x0 + s_prev * eps)
