"""Disturbance observers: the external wrench W_ext of eq. (1) from proprioception.

Two first-order observers, as a real Gen3 controller would run them at 1 kHz:

- Momentum observer for the external joint torques (De Luca et al. 2006):
  p = M(q) qd, dp/dt = tau_J + C(q, qd)^T qd - g(q) + tau_ext, and
  r = K_J (p - p(0) - integral(tau_J + C^T qd - g + r) dt), so dr/dt = K_J (tau_ext - r).
- Extended observer for the base wrench (Buondonno & De Luca 2016): the spatial momentum
  h of the robot about the base origin obeys dh/dt = W_mount + W_gravity + F_ext, so the
  same construction with the F/T reading W_mount gives a first-order estimate of
  F_ext = (sum F_i, sum r_i x F_i).

Gains: K_J = K_B = 100 1/s (10 ms time constant): fast enough that a contact is fully
seen within a 60 ms window, slow enough to attenuate 1 kHz white sensor noise by
sqrt(K dt / 2) ~ 0.22. All quantities in base_link; M, C, g and h from Pinocchio.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from scipy.signal import lfilter

from cdm_ros.constants import GRAVITY, SIM_DT
from cdm_ros.robot.contact_wrench import WRENCH_DIM
from cdm_ros.robot.loaders import load_pinocchio
from cdm_ros.robot.vec import cross

DEFAULT_GAIN_JOINT = 100.0
DEFAULT_GAIN_BASE = 100.0
GRAVITY_NORM = float(-GRAVITY[2])


def observer_gains(gain_joint: float = DEFAULT_GAIN_JOINT,
                   gain_base: float = DEFAULT_GAIN_BASE) -> np.ndarray:
    """(13,) 1/s: the observers' gain per W_ext channel (7 joint torques, 6 base)."""
    return np.repeat([gain_joint, gain_base], [7, 6]).astype(float)


def step_share(steps: np.ndarray) -> np.ndarray:
    """(..., 13) the share of a wrench step the observers' output holds `steps` (...)
    samples after it, per channel: 1 - (1 - K dt)^k (0 for k <= 0; the discrete
    first-order response at the default gains and SIM_DT)."""
    k = np.maximum(np.asarray(steps, dtype=float), 0.0)[..., None]
    return 1.0 - (1.0 - observer_gains() * SIM_DT) ** k


def momentum_rate(model: pin.Model, data: pin.Data, q: np.ndarray, qd: np.ndarray,
                  tau_total: np.ndarray) -> np.ndarray:
    """(6,) d/dt of the arm's spatial momentum about the base origin [N, N m], base_link,
    when the joints feel tau_total (7,) N m (measured plus external) at q, qd."""
    qdd = pin.aba(model, data, q, qd, tau_total)
    pin.computeCentroidalMomentumTimeVariation(model, data, q, qd, qdd)
    rate = data.dhg.vector.copy()  # [linear, angular about the CoM]
    # Written out as in `sample_signals`: at 1 kHz numpy's cross costs more than ABA.
    (cx, cy, cz), (lx, ly, lz) = data.com[0], rate[:3]
    rate[3] += cy * lz - cz * ly  # about the base origin: + com x linear
    rate[4] += cz * lx - cx * lz
    rate[5] += cx * ly - cy * lx
    return rate


class DisturbanceObserver:
    """Estimates W_ext (13,) = [tau_ext (7) N m, F_ext (3) N, T_ext (3) N m].

    Online: `update(...)` once per sample (the first call starts the observer; `reset`
    restarts it). Offline: `run(...)` over a whole recording gives the same numbers.
    """

    def __init__(self, gain_joint: float = DEFAULT_GAIN_JOINT,
                 gain_base: float = DEFAULT_GAIN_BASE, dt: float = SIM_DT) -> None:
        self.model, self.data = load_pinocchio()
        self.gains = observer_gains(gain_joint, gain_base)
        self.dt = dt
        base = self.model.inertias[0]  # base_link is static: its weight is always on the FT
        self._base_mass, self._base_com = base.mass, np.array(base.lever)
        nv = self.model.nv
        self._upper = np.triu(np.ones((nv, nv), dtype=bool))
        self._views = self._data_views()
        if not np.array_equal(GRAVITY, [0.0, 0.0, -GRAVITY_NORM]):
            raise RuntimeError("sample_signals assumes gravity along -z")
        arm_mass = self.data.mass[0]  # filled by _data_views' computeAllTerms
        self._arm_weight_z = -arm_mass * GRAVITY_NORM  # the arm's weight (0, 0, w_z) N
        base_weight = self._base_mass * GRAVITY
        self._gravity_const = np.concatenate([arm_mass * GRAVITY + base_weight,
                                              cross(self._base_com, base_weight)])
        """The gravity wrench (6,) on the FT less the arm's com x weight (which moves)."""
        self._x0: np.ndarray | None = None
        self._integral = np.zeros(WRENCH_DIM)

    def _data_views(self) -> tuple[np.ndarray, ...]:
        """Arrays viewing the Pinocchio Data members the observer reads: M (7, 7), C (7, 7),
        g (7,), hg (6,) and the CoM (3,).

        Pinocchio's Python bindings return views of Data's members, which stay in place
        from call to call; holding them saves re-wrapping five arrays at every sample.
        Checked here, so that bindings which copy fail loudly
        instead of freezing the terms.
        """
        model, data = self.model, self.data
        views = (data.M, data.C, data.g, data.hg.vector, data.com[0])
        for q in (pin.neutral(model), np.full(model.nq, 0.3)):
            v = np.linspace(-1.0, 1.0, model.nv)
            pin.computeAllTerms(model, data, q, v)
            pin.computeCoriolisMatrix(model, data, q, v)
            fresh = (data.M, data.C, data.g, data.hg.vector, data.com[0])
            if not all(np.array_equal(a, b) for a, b in zip(views, fresh)):
                raise RuntimeError("pinocchio.Data members are not returned as views")
        return views

    def _raw_terms(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, ...]:
        """Pinocchio terms of samples q, qd (S, 7): M qd (S, 7), C^T qd - g (S, 7), the
        arm's spatial momentum about its CoM (S, 6) [linear, angular] and the CoM (S, 3),
        base_link.

        Pinocchio has no batched call, so the loop over samples stays in Python; it only
        copies each sample's M, C, g, hg and CoM into (S, ...) arrays, and the products
        are then taken on all samples at once (the same products, to the bit, as for a
        one-sample batch; `update`'s own one-sample path agrees to rounding).
        """
        model, data = self.model, self.data
        all_terms, coriolis = pin.computeAllTerms, pin.computeCoriolisMatrix
        m_view, c_view, g_view, hg_view, com_view = self._views
        s, nv = len(q), model.nv
        mass, cor = np.empty((s, nv, nv)), np.empty((s, nv, nv))
        g, hg, com = np.empty((s, nv)), np.empty((s, 6)), np.empty((s, 3))
        for i, (qi, vi) in enumerate(zip(q, qd)):
            all_terms(model, data, qi, vi)  # M (upper triangle only), g, hg, com
            mass[i] = m_view
            coriolis(model, data, qi, vi)  # into data.C
            cor[i], g[i], hg[i], com[i] = c_view, g_view, hg_view, com_view
        mass = np.where(self._upper, mass, np.swapaxes(mass, 1, 2))
        p = (mass @ qd[:, :, None])[:, :, 0]
        beta = (np.swapaxes(cor, 1, 2) @ qd[:, :, None])[:, :, 0] - g
        return p, beta, hg, com

    def _signals(self, q: np.ndarray, qd: np.ndarray, tau_joint: np.ndarray,
                 wrench_mount: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Momenta x = [p, h] (S, 13) and their known rates u (S, 13), dx/dt = u + W_ext,
        for samples q, qd (S, 7), tau_joint (S, 7), wrench_mount (S, 6)."""
        p, beta, hg, com = self._raw_terms(q, qd)
        arm_mass = self.data.mass[0]
        h = hg.copy()
        h[:, 3:] += cross(com, hg[:, :3])  # angular momentum about the base origin
        weight = arm_mass * GRAVITY
        base_weight = self._base_mass * GRAVITY
        gravity = np.concatenate([
            np.broadcast_to(weight + base_weight, com.shape),
            cross(com, weight) + cross(self._base_com, base_weight)], axis=1)
        u = np.concatenate([tau_joint + beta, wrench_mount + gravity], axis=1)
        return np.concatenate([p, h], axis=1), u

    def reset(self) -> None:
        """Forget the past: the next sample starts the observer from zero."""
        self._x0 = None
        self._integral = np.zeros(WRENCH_DIM)

    def update(self, q: np.ndarray, qd: np.ndarray, tau_joint: np.ndarray,
               wrench_mount: np.ndarray) -> np.ndarray:
        """One sample: q (7,) rad, qd (7,) rad/s, measured link-side joint torques (7,)
        N m, and the F/T reading (6,) [force N, torque N m]: the wrench the mount exerts on
        base_link, at the base origin in base_link axes. Returns the W_ext estimate (13,)."""
        x, u = self.sample_signals(np.asarray(q, float), np.asarray(qd, float),
                                    np.asarray(tau_joint, float),
                                    np.asarray(wrench_mount, float))
        return self._advance(x, u)

    def _advance(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The estimate at a sample of momenta x (13,) and known rates u (13,); the
        integral moves on to the next sample."""
        if self._x0 is None:
            self._x0 = x
        r = self.gains * (x - self._x0 - self._integral)
        self._integral += (u + r) * self.dt
        return r

    def update_with_innovation(self, q: np.ndarray, qd: np.ndarray, tau_joint: np.ndarray,
                               wrench_mount: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`update`, and the sample's base F/T innovation nu (6,) [N, N m] from the
        estimate it returns (`cdm_ros.estimation.innovation`): (W_ext_hat (13,), nu)."""
        q, qd = np.asarray(q, float), np.asarray(qd, float)
        tau_joint = np.asarray(tau_joint, float)
        x, u = self.sample_signals(q, qd, tau_joint, np.asarray(wrench_mount, float))
        r = self._advance(x, u)
        return r, self._innovation(q, qd, tau_joint, u, r)

    def innovation(self, q: np.ndarray, qd: np.ndarray, tau_joint: np.ndarray,
                   wrench_mount: np.ndarray, w_ext: np.ndarray) -> np.ndarray:
        """The base F/T innovation nu (6,) [N, N m] of one sample (q (7,) rad, qd (7,)
        rad/s, tau_joint (7,) N m, wrench_mount (6,)) given the estimate W_ext_hat (13,)
        at it (what `update` or `run` gave); the observer's state is left alone."""
        q, qd = np.asarray(q, float), np.asarray(qd, float)
        tau_joint = np.asarray(tau_joint, float)
        _, u = self.sample_signals(q, qd, tau_joint, np.asarray(wrench_mount, float))
        return self._innovation(q, qd, tau_joint, u, np.asarray(w_ext, float))

    def _innovation(self, q: np.ndarray, qd: np.ndarray, tau_joint: np.ndarray,
                    u: np.ndarray, w_ext: np.ndarray) -> np.ndarray:
        rate = momentum_rate(self.model, self.data, q, qd, tau_joint + w_ext[:7])
        return u[7:] + w_ext[7:] - rate  # dh/dt = W_mount + W_gravity + F_ext

    def sample_signals(self, q: np.ndarray, qd: np.ndarray, tau_joint: np.ndarray,
                        wrench_mount: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`_signals` of one sample, x (13,) and u (13,), written for one sample: the
        (S, ...) path costs ~50 us of numpy overhead per call at S = 1, ten times the
        Pinocchio calls, and dob_node calls this at 1 kHz. Equal to `_signals` to
        rounding (test_dob)."""
        model, data = self.model, self.data
        m_view, c_view, g_view, hg_view, com_view = self._views
        pin.computeAllTerms(model, data, q, qd)  # M (upper triangle only), g, hg, com
        p = np.where(self._upper, m_view, m_view.T) @ qd
        pin.computeCoriolisMatrix(model, data, q, qd)
        beta = c_view.T @ qd - g_view
        (cx, cy, cz), (lx, ly, lz) = com_view, hg_view[:3]
        h = hg_view.copy()
        h[3] += cy * lz - cz * ly  # angular momentum about the base origin: + com x l
        h[4] += cz * lx - cx * lz
        h[5] += cx * ly - cy * lx
        wz = self._arm_weight_z  # at the arm's CoM
        gravity = self._gravity_const.copy()
        gravity[3] += cy * wz  # + com x weight
        gravity[4] -= cx * wz
        return (np.concatenate([p, h]),
                np.concatenate([tau_joint + beta, wrench_mount + gravity]))

    def run(self, q: np.ndarray, qd: np.ndarray, tau_joint: np.ndarray,
            wrench_mount: np.ndarray) -> np.ndarray:
        """A whole recording (S, ...) from a fresh start: W_ext estimates (S, 13).

        Same discrete observer as `update`; the integral's linear recursion
        I[n+1] = (1 - K dt) I[n] + dt (u[n] + K (x[n] - x[0])), I[0] = 0, is a filter.
        """
        x, u = self._signals(np.asarray(q, float), np.asarray(qd, float),
                             np.asarray(tau_joint, float), np.asarray(wrench_mount, float))
        k, x0 = self.gains, x[0]
        v = u + k * (x - x0)
        integral = np.empty_like(v)
        # one filter call per distinct gain (all 13 channels share one by default)
        for gain in np.unique(k):
            ch = k == gain
            integral[:, ch] = lfilter([0.0, self.dt], [1.0, -(1.0 - gain * self.dt)],
                                      v[:, ch], axis=0)
        r = k * (x - x0 - integral)
        self._x0, self._integral = x0, integral[-1] + (u[-1] + r[-1]) * self.dt
        return r
