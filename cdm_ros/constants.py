"""Physical constants and the paper's settings, defined once.

Every module that needs one of these numbers imports it from here; nodes expose the
ones a user may tune as ROS parameters with these values as defaults.
Units: SI (metres, newtons, newton-metres, seconds, radians).
"""

from __future__ import annotations

import numpy as np

# --- robot -----------------------------------------------------------------
N_JOINTS: int = 7
"""Degrees of freedom of the Gen3 arm (n_q in the paper)."""

GRAVITY: np.ndarray = np.array([0.0, 0.0, -9.81])
"""Gravity in the base frame (m/s^2); MuJoCo and Pinocchio both default to this."""

# --- simulation (paper, dataset section) -------------------------------------
SIM_DT: float = 1e-3
"""Simulation and sensor period (s): 1 kHz."""

TRAJECTORY_STEPS: int = 300
"""Steps per simulated trajectory: 300 ms at 1 kHz."""

SECOND_CONTACT_STEP: int = 150
"""Step at which the second contact starts (150 ms); the first starts at step 0."""

FORCE_MAGNITUDE_RANGE_N: tuple[float, float] = (10.0, 25.0)
"""Contact force magnitude range (N), drawn uniformly."""

FRICTION_MU: float = 0.5
"""Coulomb friction coefficient of the contact friction cone (scenarios and QP)."""

# --- observation window and sampling ------------------------------------------
WINDOW_STEPS: int = 60
"""Observation window length T (steps at 1 kHz): 60 ms."""

SEGMENT_STRIDE_RANGE: tuple[int, int] = (15, 45)
"""Random stride (steps, inclusive) between dataset segments of one trajectory."""

N_SAMPLES: int = 64
"""n_p: number of candidate contact points drawn per inference."""

LOOP_PERIOD_S: float = 0.016
"""cdm_node inference period (s): 16 ms, i.e. 62.5 Hz."""

# --- diffusion ---------------------------------------------------------------
DIFFUSION_STEPS: int = 1000
"""K: number of training diffusion steps."""

DDIM_STEPS: int = 10
"""Uniformly spaced denoising steps at inference (DDIM), as in the paper."""

DDIM_TAIL: tuple[int, ...] = (50, 20, 5)
"""Extra DDIM steps k below the last uniform one (100), run after it: 13 network calls
instead of 10. The uniform chain's last step jumps from k = 100 (noise ~5 cm) to the
clean sample in one prediction, which is what leaves samples off the surface; a few
low-noise steps let the SDF features pull them on. These three: about as close to the
surface as the best tail tried, with fewer steps, and closer than 20 uniform steps
(docs/eval/settings.md#ddim-tail). `()` is the paper's sampler."""

# --- contact states ------------------------------------------------------------
CONTACT_STATES: tuple[str, ...] = ("single", "trans_dual", "steady_dual")
"""Labels of the paper's dataset figure, in this order (integer codes 0, 1, 2)."""

STATE_SINGLE, STATE_TRANS_DUAL, STATE_STEADY_DUAL = 0, 1, 2

DEVICES: tuple[str, ...] = ("cpu", "cuda")
"""Where the runtime's networks run: onnxruntime's CPU provider, or its CUDA provider
(with the CPU one behind it for any operator CUDA lacks)."""

FORCE_PRIOR_N_PER_S = 10.0
"""Growth (N per second of age) of a remembered contact force's standard deviation in
the refinement's force prior (`cdm_ros.inference.refinement`). Chosen on validation
seed 900 as the best C-RMSE-2 in the clean and the varying-force worlds, of the order of
the latter's steepest force drift; figures: docs/eval/settings.md#force-prior."""
PAIR_SEARCH = 32
"""Samples the refinement's pair search tries as contact 1 of a dual estimate without
history (`cdm_ros.inference.second_contact`). Chosen on validation seeds 901 and 902;
figures: docs/eval/settings.md#pair-search."""
REFINE_MIN_S = 0.0
"""Default `RefiningEngine.refine_min_s` (cdm_node `refine_min_s`): 0, the refinement
always runs, also when the inference left no time before the cycle's deadline. With
3 ms (what the refinement takes at least when the deadline stops its iterations at
once) `cdm demo` published 50 instead of 45 Hz and doubled the live dual-contact errors:
docs/eval/settings.md#cycle-budget."""
