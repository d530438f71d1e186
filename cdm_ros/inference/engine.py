"""The CDM inference engine: SDF + classifier + DDIM over onnxruntime, with history.

No rclpy, no torch. One `CDMEngine.step(observation)` is one iteration of the paper's
Algorithm 2 (CDM-Inference):
  1. encode the observation window and the historical result X_hat_Ts (once),
  2. denoise n_p = 64 points from N(0, I) with the model card's sampler (DDIM: the
     paper's 10 uniform steps and the low-noise tail of constants.DDIM_TAIL), each step
     conditioned on the SDF features of the current points (pointwise FiLM),
  3. the classifier says single or dual contact; when single, X_hat_Ts <- X_hat_t,
  4. k-means centres of the samples for the predicted number of contacts.
The history goes back to N(0, I) when the contact ends (`reset_history`, called by the
node when no contact is detected, or on request). The engine owns it: `history` reads it
(a `History`), `set_history` puts back one read earlier (what `RefiningEngine` does when
physics overrules the classifier).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cdm_ros.clustering import kmeans
from cdm_ros.constants import N_SAMPLES
from cdm_ros.diffusion import NoiseSchedule, sample, sampler_from_config
from cdm_ros.inference.model_files import ModelFiles, execution_providers
from cdm_ros.model.features import quat_to_rotation, sdf_feature_vector
from cdm_ros.observation import Observation, global_features

VARIANTS = {"sdf": ("encoder", "denoiser"), "nosdf": ("encoder_nosdf", "denoiser_nosdf")}
"""Denoiser variants: with the pointwise SDF FiLM (the paper's CDM) and without
(the Experiment #2 ablation)."""


@dataclass
class ContactEstimate:
    """One inference. Points in base_link (m)."""

    samples_base: np.ndarray
    """(n_p, 3) samples of the contact-point posterior."""
    n_contacts: int
    """Predicted number of contacts (1 or 2), from the classifier."""
    p_dual: float
    """Classifier probability of dual contact."""
    centers_base: np.ndarray
    """(n_contacts, 3) k-means centres of the samples."""
    history_used: bool
    """True when X_hat_Ts came from an earlier single-contact result (not N(0, I))."""
    latency_ms: float
    link_distance: np.ndarray | None = None
    """(n_p, 7) SDF-network distance (m) of each sample to each link, when computed: with
    the SDF denoiser, those of the last DDIM step's input (k = DDIM_TAIL[-1], within a few
    mm of the sample), which the sampler has computed anyway; it serves to tell which link
    a sample is on."""
    labels: np.ndarray | None = None
    """(n_p,) k-means cluster of each sample (index into centers_base), when computed."""
    degraded: bool = False
    """A deadline cut the work short (the refinement's iterations, `RefiningEngine`)."""


@dataclass(frozen=True)
class History:
    """Algorithm 2's historical result X_hat_Ts, as the denoiser's encoder takes it."""

    points_norm: np.ndarray
    """(n_p, 3) float32, normalised point units: the latest single-contact samples, or a
    draw of N(0, I) (null-conditioning)."""
    informed: bool
    """True when points_norm came from an earlier single-contact result."""


_ONNX_DTYPES = {"tensor(float)": np.float32, "tensor(int64)": np.int64,
                "tensor(double)": np.float64, "tensor(int32)": np.int32}


class _Session:
    """An onnxruntime session fed positionally, with dtypes taken from the model."""

    def __init__(self, files: ModelFiles, name: str, threads: int,
                 providers: list[str] | None = None) -> None:
        self.name = name
        self.session = files.session(name, threads, providers)
        self.inputs = [(i.name, _ONNX_DTYPES[i.type]) for i in self.session.get_inputs()]

    def __call__(self, *arrays: np.ndarray) -> list[np.ndarray]:
        if len(arrays) != len(self.inputs):
            raise ValueError(f"{self.name}.onnx takes {len(self.inputs)} inputs")
        feed = {n: np.ascontiguousarray(a, dtype=t) for (n, t), a in zip(self.inputs, arrays)}
        return self.session.run(None, feed)


class CDMEngine:
    """Loads `models/` and samples contact points for observations."""

    def __init__(self, model_dir: Path | None = None, variant: str = "sdf",
                 n_samples: int = N_SAMPLES, ddim_steps: int | None = None, seed: int = 0,
                 threads: int = 1, ddim_tail: tuple[int, ...] | None = None,
                 device: str = "cpu") -> None:
        """The sampler is the model card's (`sampler_from_config`); ddim_steps and
        ddim_tail, when given, replace its steps and tail. device: "cpu" or "cuda"
        (`model_files.execution_providers`); when CUDA cannot be used the engine runs on
        the CPU and `device_note` says why (else None)."""
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {sorted(VARIANTS)}")
        self.files = ModelFiles.open(model_dir)
        providers, self.device_note = execution_providers(device)
        self.norm = self.files.normalization
        encoder, denoiser = VARIANTS[variant]
        self.use_sdf = variant == "sdf"
        self.encoder = _Session(self.files, encoder, threads, providers)
        self.denoiser = _Session(self.files, denoiser, threads, providers)
        self.classifier = _Session(self.files, "classifier", threads, providers)
        self.sdf = _Session(self.files, "sdf", threads, providers)
        self.providers = self.sdf.session.get_providers()
        schedule = NoiseSchedule.from_config(self.files.card["schedule"])
        self.sampler = sampler_from_config(schedule, self.files.card.get("sampler", {}),
                                           ddim_steps, ddim_tail)
        self.n_samples = n_samples
        self.rng = np.random.default_rng(seed)
        self.reset_history()

    # --- Algorithm 2 state ---------------------------------------------------------
    @property
    def history(self) -> History:
        """The current X_hat_Ts (read-only; `set_history` to put one back)."""
        return self._history

    def set_history(self, history: History) -> None:
        """Make `history` (one read from `history` earlier) the current X_hat_Ts."""
        self._history = history

    def reset_history(self) -> None:
        """X_hat_Ts ~ N(0, I): no knowledge of an earlier contact (null-conditioning)."""
        self._history = History(self._null_history(), informed=False)

    def _null_history(self) -> np.ndarray:
        return self.rng.standard_normal((self.n_samples, 3)).astype(np.float32)

    def step(self, obs: Observation, deadline_s: float | None = None) -> ContactEstimate:
        """One iteration of Algorithm 2: sample with the current history, then update it.
        deadline_s is accepted for the runtime's sake and not used: the sampler's 13
        network calls are the fixed part of the cycle (the refinement is the anytime
        part, `RefiningEngine`)."""
        samples_norm, estimate = self._infer(obs, self._history)
        if estimate.n_contacts == 1:  # single contact: the history of what follows
            self._history = History(samples_norm.copy(), informed=True)
        return estimate

    def infer(self, obs: Observation, history_norm: np.ndarray | None = None
              ) -> ContactEstimate:
        """One stateless inference; history_norm (n_p, 3) normalised X_hat_Ts, None for
        null-conditioning."""
        history = (History(self._null_history(), informed=False) if history_norm is None
                   else History(history_norm, informed=True))
        return self._infer(obs, history)[1]

    def _infer(self, obs: Observation, history: History
               ) -> tuple[np.ndarray, ContactEstimate]:
        """(normalised samples (n_p, 3), the estimate) of one inference with `history`."""
        t0 = time.perf_counter()
        features = self._features(obs)
        p_dual = self.classify_features(features)
        rot = quat_to_rotation(obs.link_quat.astype(np.float32))
        samples, distance = self._sample(features, obs, rot, history.points_norm)
        return samples, self._estimate(samples, p_dual, history.informed, t0, obs, rot,
                                       distance)

    # --- pieces ----------------------------------------------------------------------
    def _features(self, obs: Observation) -> np.ndarray:
        return global_features(obs.wrench, obs.q, obs.link_pos, obs.link_quat, self.norm)[None]

    def classify_features(self, features: np.ndarray) -> float:
        logits = self.classifier(features)[0][0].astype(np.float64)
        z = logits - logits.max()
        return float(np.exp(z[1]) / np.exp(z).sum())

    def _sample(self, features: np.ndarray, obs: Observation, rot: np.ndarray,
                history_norm: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The sampler from N(0, I) to n_p normalised samples (P, 3), and the SDF
        distances (P, 7) m of the last step's input (None without the SDF FiLM); rot
        (7, 3, 3) the link rotations of obs (`quat_to_rotation`, once per inference)."""
        cond = self.encoder(features, history_norm[None])[0]
        last_distance: list[np.ndarray] = []

        def eps_at(x: np.ndarray, k: int) -> np.ndarray:
            args = [x[None]]
            if self.use_sdf:
                points = self.norm.denormalize_points(x).astype(np.float32)
                distance, direction = self.sdf(points, obs.link_pos, rot)
                last_distance[:] = [distance]
                args.append(sdf_feature_vector(distance, direction)[None])
            return self.denoiser(*args, cond, np.array([k]))[0][0]

        x = self.rng.standard_normal((self.n_samples, 3)).astype(np.float32)
        x = sample(self.sampler, x, eps_at, self.rng)
        return x, (last_distance[0] if last_distance else None)

    def _estimate(self, samples_norm: np.ndarray, p_dual: float, used: bool, t0: float,
                  obs: Observation, rot: np.ndarray, distance: np.ndarray | None
                  ) -> ContactEstimate:
        samples = self.norm.denormalize_points(samples_norm.astype(np.float64))
        n_c = 2 if p_dual >= 0.5 else 1
        clusters = kmeans(samples, n_c, seed=0)
        if distance is None:  # which link each sample is on, for the refinement
            distance = self.sdf(samples.astype(np.float32), obs.link_pos, rot)[0]
        return ContactEstimate(samples, n_c, p_dual, clusters.centers, used,
                               (time.perf_counter() - t0) * 1e3, distance, clusters.labels)
