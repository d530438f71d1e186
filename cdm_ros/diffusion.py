"""Noise schedule, samplers (DDIM, DDPM) and the one sampling loop, NumPy only.

The paper's section "Denoising diffusion probabilistic models". NumPy only: the runtime
samples with these classes around onnxruntime sessions, the training code uses the same
schedule on torch tensors (`add_noise` duck-types).

Indexing follows the paper: diffusion steps are k = 1..K and every per-step array has
K + 1 entries indexed by k, with entry 0 standing for the clean data (beta_0 = 0,
alpha_bar_0 = 1). So `alphas_cumprod[k]` is the paper's alpha_bar_k and a DDIM step to
k_prev = 0 returns the x^[0] estimate.

    q(x^[k] | x^[0]) = N(sqrt(alpha_bar_k) x^[0], (1 - alpha_bar_k) I)          (eq. 4)

DDIM (Song et al. 2021), deterministic (eta = 0, the shipped models' sampler), from
step k to k_prev < k:

    x0_hat    = (x^[k] - sqrt(1 - alpha_bar_k) eps) / sqrt(alpha_bar_k)
    x^[k_prev] = sqrt(alpha_bar_k_prev) x0_hat + sqrt(1 - alpha_bar_k_prev) eps

Which schedule is the default (cosine), and why, is recorded in `DEFAULT_SCHEDULE`'s
docstring; with it alpha_bar_K ~ 0, so the noised history at k_h ~ K and the
null-conditioning history N(0, I) of Remark 1 coincide.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from cdm_ros.constants import DDIM_STEPS, DIFFUSION_STEPS

PAPER_BETA_RANGE: tuple[float, float] = (1e-6, 1e-3)
"""The paper's linear schedule (beta_1, beta_K) for K = 1000: alpha_bar_K ~ 0.61."""

COSINE_OFFSET = 0.008
"""s of Nichol & Dhariwal (2021): keeps beta_1 from being vanishingly small."""

COSINE_MAX_BETA = 0.999
"""Nichol & Dhariwal clip beta_k at 0.999 so the last steps stay well defined."""

DEFAULT_CLIP_SAMPLE = 5.0
"""Bound on |x0_hat| per coordinate, in normalised point units (one unit is the contact
points' std, about 0.21 m): every training target has |x| < 4.0, so 5 (about 1 m around
the contacts' mean) only cuts off what cannot be a contact."""


@dataclass(frozen=True, eq=False)
class NoiseSchedule:
    """A variance schedule beta_1..beta_K and what follows from it.

    Attributes (all float64 arrays of shape (K + 1,), indexed by the paper's k):
        betas: beta_k, with betas[0] = 0.
        alphas: alpha_k = 1 - beta_k.
        alphas_cumprod: alpha_bar_k = prod_{i <= k} alpha_i, with alphas_cumprod[0] = 1.
    name: "linear" or "cosine"; params: the constructor's parameters (linear: beta_start,
    beta_end). `config()` describes the schedule for the model card, `from_config`
    rebuilds it.
    """

    name: str
    betas: np.ndarray
    params: dict

    def __post_init__(self) -> None:
        betas = np.asarray(self.betas, dtype=np.float64)
        if betas.ndim != 1 or len(betas) < 2 or betas[0] != 0.0:
            raise ValueError("betas must be (K + 1,) with betas[0] = 0 (the clean data)")
        if np.any(betas[1:] <= 0.0) or np.any(betas >= 1.0):
            raise ValueError("betas_k must lie in (0, 1) for k = 1..K")
        betas.setflags(write=False)
        object.__setattr__(self, "betas", betas)
        alphas = 1.0 - betas
        alphas_cumprod = np.cumprod(alphas)
        for a in (alphas, alphas_cumprod):
            a.setflags(write=False)
        object.__setattr__(self, "alphas", alphas)
        object.__setattr__(self, "alphas_cumprod", alphas_cumprod)

    # --- constructors --------------------------------------------------------------
    @classmethod
    def linear(cls, beta_start: float = PAPER_BETA_RANGE[0],
               beta_end: float = PAPER_BETA_RANGE[1],
               steps: int = DIFFUSION_STEPS) -> NoiseSchedule:
        """beta_k linear in k from beta_start (k = 1) to beta_end (k = K) (DDPM, paper)."""
        betas = np.concatenate([[0.0], np.linspace(beta_start, beta_end, steps)])
        return cls("linear", betas, {"beta_start": beta_start, "beta_end": beta_end})

    @classmethod
    def cosine(cls, steps: int = DIFFUSION_STEPS) -> NoiseSchedule:
        """alpha_bar(t) = cos^2(pi/2 (t + s)/(1 + s)), t = k/K (Nichol & Dhariwal 2021).

        beta_k = 1 - alpha_bar(k/K) / alpha_bar((k-1)/K), clipped at 0.999, so
        alpha_bar_K ~ 1e-9: x^[K] is white noise.
        """
        t = np.arange(steps + 1, dtype=np.float64) / steps
        f = np.cos((t + COSINE_OFFSET) / (1 + COSINE_OFFSET) * math.pi / 2) ** 2
        betas = np.minimum(1.0 - f[1:] / f[:-1], COSINE_MAX_BETA)
        return cls("cosine", np.concatenate([[0.0], betas]), {})

    @classmethod
    def from_config(cls, config: dict) -> NoiseSchedule:
        """Rebuild a schedule from `config()` (e.g. read back from a model card)."""
        steps = int(config.get("K", DIFFUSION_STEPS))
        if config["name"] == "linear":
            return cls.linear(config["beta_start"], config["beta_end"], steps)
        if config["name"] == "cosine":
            return cls.cosine(steps)
        raise ValueError(f"unknown schedule {config['name']!r}")

    def config(self) -> dict:
        """JSON-able description: name, constructor parameters, K, beta range, alpha_bar_K."""
        return {"name": self.name, **self.params, "K": self.steps,
                "beta_1": float(self.betas[1]), "beta_K": float(self.betas[-1]),
                "alpha_bar_K": float(self.alphas_cumprod[-1])}

    # --- queries ------------------------------------------------------------------------
    @property
    def steps(self) -> int:
        """K, the number of diffusion steps."""
        return len(self.betas) - 1

    def add_noise(self, x0: Any, eps: Any, k: Any) -> Any:
        """x^[k] = sqrt(alpha_bar_k) x0 + sqrt(1 - alpha_bar_k) eps   (eq. 4).

        x0, eps: arrays of the same shape (B, ...), NumPy or torch (duck-typed: only
        `*`, `+` and the leading axis are used). k: int or integer array (B,) in 0..K,
        of the same library as x0 (torch tensors are indexed on their own device).
        """
        a, s = self.signal_noise(k, like=x0)
        return a * x0 + s * eps

    def signal_noise(self, k: Any, like: Any) -> tuple[Any, Any]:
        """(sqrt(alpha_bar_k), sqrt(1 - alpha_bar_k)) shaped to broadcast against `like`.

        k an int gives scalars; k an array (B,) gives arrays (B, 1, ..., 1) of the type,
        dtype and device of `like`.
        """
        abar = self.alphas_cumprod
        if isinstance(k, int | np.integer) or (isinstance(k, np.ndarray) and k.ndim == 0):
            return math.sqrt(abar[int(k)]), math.sqrt(1.0 - abar[int(k)])
        if _is_torch(like):  # build the table on like's device, in its dtype
            a = like.new_tensor(abar)[k.to(like.device).long()]
        else:
            a = abar[np.asarray(k, dtype=np.int64)].astype(like.dtype)
        shape = (-1,) + (1,) * (like.ndim - 1)
        return (a ** 0.5).reshape(shape), ((1 - a) ** 0.5).reshape(shape)


def _is_torch(x: Any) -> bool:
    """True for a torch tensor (without importing torch: the runtime has none)."""
    return not isinstance(x, np.ndarray) and hasattr(x, "new_tensor")


class Sampler(Protocol):
    """What the runtime and the validation need of a sampler (diffusers' scheduler shape).

    Built from the model card's `sampler` entry (`sampler_from_config`), so that DDIM,
    DDPM or a future sampler is a change of configuration: `set_timesteps` chooses the
    chain, `step_pairs` lists it, `step` moves x^[k] to x^[k_prev] given the network's
    eps, `config` describes it for the model card.
    """

    name: str
    schedule: NoiseSchedule

    def set_timesteps(self, n_steps: int, tail: tuple[int, ...] = ()) -> None: ...

    def timesteps(self) -> np.ndarray: ...

    def step_pairs(self) -> list[tuple[int, int]]: ...

    def step(self, eps: np.ndarray, k: int, x_k: np.ndarray, k_prev: int,
             rng: np.random.Generator | None = None) -> np.ndarray: ...

    def config(self) -> dict: ...


class DDIMSampler:
    """DDIM (Song et al. 2021) over a `NoiseSchedule`, NumPy arrays; eta = 0 (the
    default, what the shipped models use) is deterministic.

    Usage (the network is anything that returns eps for (x_k, k))::

        sampler = DDIMSampler(schedule, n_steps=10)
        x = rng.standard_normal((64, 3))          # x^[K]
        x = sample(sampler, x, eps_model)         # the x^[0] estimate

    clip_sample: if set, x0_hat is clipped to [-clip_sample, clip_sample] (and eps made
    consistent with the clipped x0_hat, as in `diffusers`' DDIMScheduler). With a schedule
    whose alpha_bar_K ~ 0 (cosine) the first x0_hat divides by sqrt(alpha_bar_K) ~ 3e-5;
    the clip keeps a small eps error there from throwing points far away.
    tail: extra steps after the uniform ones (plain DDIM when empty).
    eta: the share of the posterior's noise added back per step (Song et al. eq. 16):
        sigma = eta sqrt((1 - abar_prev) / (1 - abar_k)) sqrt(1 - abar_k / abar_prev);
    eta = 1 is DDPM's ancestral sampler on the chosen steps; a step with sigma > 0 needs
    an rng.
    """

    name = "ddim"

    def __init__(self, schedule: NoiseSchedule, n_steps: int = DDIM_STEPS,
                 clip_sample: float | None = DEFAULT_CLIP_SAMPLE,
                 tail: tuple[int, ...] = (), eta: float = 0.0) -> None:
        if not 0.0 <= eta <= 1.0:
            raise ValueError(f"eta must be in [0, 1], got {eta}")
        self.schedule = schedule
        self.clip_sample = clip_sample
        self.eta = float(eta)
        self.set_timesteps(n_steps, tail)

    @classmethod
    def from_config(cls, schedule: NoiseSchedule, config: Mapping[str, Any],
                    n_steps: int | None = None, tail: tuple[int, ...] | None = None
                    ) -> DDIMSampler:
        """From a model card's `sampler` entry (`config()`); n_steps and tail, when
        given, replace the card's (e.g. `cdm eval --ddim-tail none`)."""
        return cls(schedule, int(config.get("steps", DDIM_STEPS)) if n_steps is None
                   else n_steps, clip_sample=config.get("clip_sample"),
                   tail=tuple(config.get("tail", ())) if tail is None else tail,
                   eta=float(config.get("eta", 0.0)))

    def set_timesteps(self, n_steps: int, tail: tuple[int, ...] = ()) -> None:
        """The chain: n_steps uniform steps from K ("trailing", `timesteps`), then tail."""
        if not 1 <= n_steps <= self.schedule.steps:
            raise ValueError(f"n_steps must be in 1..{self.schedule.steps}, got {n_steps}")
        self.n_steps = n_steps
        self.tail = tuple(int(k) for k in tail)
        last_uniform = int(self._uniform()[-1])
        if any(not 1 <= k < last_uniform for k in self.tail) or any(
                b >= a for a, b in zip(self.tail, self.tail[1:])):
            raise ValueError(f"tail must descend strictly within 1..{last_uniform - 1} "
                             f"(below the last uniform step), got {self.tail}")

    def config(self) -> dict:
        """JSON-able description, read back by `from_config` (the model card's entry)."""
        return {"name": self.name, "eta": self.eta, "steps": self.n_steps,
                "tail": list(self.tail), "timesteps": [int(k) for k in self.timesteps()],
                "clip_sample": self.clip_sample}

    def _uniform(self) -> np.ndarray:
        K, n = self.schedule.steps, self.n_steps
        return np.round(K - np.arange(n) * K / n).astype(np.int64)

    def timesteps(self) -> np.ndarray:
        """(n_steps + len(tail),) int64 steps k, strictly descending, from K down to >= 1.

        "Trailing" spacing (Lin et al. 2024): the first step is always k = K, the state
        the sampler starts from (white noise), e.g. K = 1000, n = 10 -> 1000, 900, ..., 100;
        then the `tail` steps, e.g. (50, 20, 5) (constants.DDIM_TAIL explains why).
        """
        return np.concatenate([self._uniform(), np.asarray(self.tail, dtype=np.int64)])

    def step_pairs(self) -> list[tuple[int, int]]:
        """[(k, k_prev), ...] for the whole chain, the last k_prev being 0 (clean)."""
        ks = [int(k) for k in self.timesteps()]
        return list(zip(ks, [*ks[1:], 0]))

    def predict_x0(self, eps: np.ndarray, k: int, x_k: np.ndarray) -> np.ndarray:
        """x0_hat = (x^[k] - sqrt(1 - alpha_bar_k) eps) / sqrt(alpha_bar_k), clipped if set."""
        a, s = self.schedule.signal_noise(k, like=x_k)
        x0 = (x_k - s * eps) / a
        if self.clip_sample is not None:
            x0 = np.clip(x0, -self.clip_sample, self.clip_sample)
        return x0

    def step(self, eps: np.ndarray, k: int, x_k: np.ndarray, k_prev: int,
             rng: np.random.Generator | None = None) -> np.ndarray:
        """One DDIM update x^[k] -> x^[k_prev] (0 <= k_prev < k <= K).

        eps: the network's noise prediction at (x_k, k), same shape as x_k; rng: the
        noise of a step with eta > 0 (unused at eta = 0).
        """
        if not 0 <= k_prev < k <= self.schedule.steps:
            raise ValueError(f"need 0 <= k_prev < k <= K, got k={k}, k_prev={k_prev}")
        x0 = self.predict_x0(eps, k, x_k)
        if self.clip_sample is not None:  # the eps that the clipped x0 implies
            a, s = self.schedule.signal_noise(k, like=x_k)
            eps = (x_k - a * x0) / s
        a_prev, s_prev = self.schedule.signal_noise(k_prev, like=x_k)
        sigma = self.sigma(k, k_prev)
        if sigma == 0.0:
            return a_prev * x0 + s_prev * eps
        if rng is None:
            raise ValueError(f"a {self.name} step with eta = {self.eta} needs an rng")
        noise = rng.standard_normal(x_k.shape).astype(x_k.dtype)
        return a_prev * x0 + math.sqrt(s_prev ** 2 - sigma ** 2) * eps + sigma * noise

    def sigma(self, k: int, k_prev: int) -> float:
        """The standard deviation of the noise added by the step k -> k_prev."""
        abar = self.schedule.alphas_cumprod
        if self.eta == 0.0 or k_prev == 0:
            return 0.0
        ratio = (1.0 - abar[k_prev]) / (1.0 - abar[k]) * (1.0 - abar[k] / abar[k_prev])
        return self.eta * math.sqrt(max(ratio, 0.0))


class DDPMSampler(DDIMSampler):
    """DDPM's ancestral sampler (Ho et al. 2020) on the chosen steps: DDIM with eta = 1,
    whose step adds the posterior q(x^[k_prev] | x^[k], x0_hat)'s own noise."""

    name = "ddpm"

    def __init__(self, schedule: NoiseSchedule, n_steps: int = DDIM_STEPS,
                 clip_sample: float | None = DEFAULT_CLIP_SAMPLE,
                 tail: tuple[int, ...] = (), eta: float = 1.0) -> None:
        if eta != 1.0:
            raise ValueError("DDPM is eta = 1; use ddim for another eta")
        super().__init__(schedule, n_steps, clip_sample, tail, eta=1.0)


SAMPLERS: dict[str, type[DDIMSampler]] = {"ddim": DDIMSampler, "ddpm": DDPMSampler}
"""Sampler classes by the model card's `sampler.name`."""


def sampler_from_config(schedule: NoiseSchedule, config: Mapping[str, Any],
                        n_steps: int | None = None, tail: tuple[int, ...] | None = None
                        ) -> Sampler:
    """The sampler a model card's `sampler` entry describes (name "ddim" when absent)."""
    name = config.get("name", "ddim")
    if name not in SAMPLERS:
        raise ValueError(f"unknown sampler {name!r} (known: {', '.join(SAMPLERS)})")
    return SAMPLERS[name].from_config(schedule, config, n_steps, tail)


def sample(sampler: Sampler, x_K: np.ndarray, eps_at: Callable[[np.ndarray, int], np.ndarray],
           rng: np.random.Generator | None = None) -> np.ndarray:
    """Run the whole chain: x^[K] (any shape, normalised units) to the x^[0] estimate.

    eps_at(x_k, k) is the network's noise prediction at x_k (same shape); it is where
    the caller conditions (SDF features of the current points, the encoded window). The
    one sampling loop of the package: the runtime (`inference.engine`) and the held-out
    validation of training (`model.validation`) both run it.
    """
    x = x_K
    for k, k_prev in sampler.step_pairs():
        x = sampler.step(eps_at(x, k), k, x, k_prev, rng).astype(x_K.dtype, copy=False)
    return x


DEFAULT_SCHEDULE = "cosine"
"""Schedule of the shipped denoisers: cosine, not the paper's linear.

alpha_bar_K: linear 1e-6 -> 1e-3 (paper) 0.61, cosine 2.4e-9. With 0.61, x^[K] =
0.78 x0 + 0.63 eps is far from the N(0, I) the sampler starts from, and a history
noised with the same schedule never loses its information (null-conditioning is then
only seen through explicit N(0, I) draws). In short runs with everything else equal,
cosine gave the lower M-RMSE in every contact state and samples nearer the surface;
figures: docs/eval/settings.md#noise-schedule.
"""
