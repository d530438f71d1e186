"""Algorithm 2 with a refined output: `RefiningEngine` wraps a `CDMEngine`, refines each
estimate (`Refinement`) and tracks the refined contacts from one estimate to the next.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from cdm_ros.constants import LOOP_PERIOD_S, REFINE_MIN_S
from cdm_ros.inference.engine import CDMEngine, ContactEstimate
from cdm_ros.inference.refinement import RefinedEstimate, Refinement
from cdm_ros.inference.tracked import Anchor, force_jump
from cdm_ros.observation import Observation


class RefiningEngine:
    """A CDMEngine whose published output is refined (cdm_node's `refine` parameter).

    Algorithm 2's history stays the engine's own (unrefined) samples, as in the paper.
    Beside it the refinement keeps its own: the best refined point of the latest
    single-contact estimate (an `Anchor`), which anchors contact 1 of the dual estimates
    that follow, so that the second contact is searched for with the first one known,
    and the best refined pair of the latest dual estimate. Both are refined again as one
    more candidate in the next estimate of their kind (the contacts are tracked).
    The returned estimate carries the n_p-sample cloud with the refined points in place
    of the samples they started from, and the best refined candidate as the centres.
    """

    def __init__(self, engine: CDMEngine, refinement: Refinement | None = None,
                 period_s: float = LOOP_PERIOD_S,
                 refine_min_s: float = REFINE_MIN_S) -> None:
        self.engine = engine
        self.refinement = refinement or Refinement()
        self.period_s = period_s
        self.refine_min_s = refine_min_s
        """Least time the deadline must leave after the inference for the refinement to
        run at all (`refine_step`); 0: it always runs."""
        self.unrefined = 0
        """Steps whose refinement the deadline left out."""
        self.anchor: Anchor | None = None
        self.pair: tuple[Anchor, Anchor] | None = None
        self._pending: Anchor | None = None  # a single estimate held back
        self.anchor_holds = 0
        """Single estimates that did not replace the anchor (`_update_anchor`)."""

    def reset_history(self) -> None:
        self.engine.reset_history()
        self.anchor = self.pair = self._pending = None

    def refine_step(self, obs: Observation, deadline_s: float | None = None
                    ) -> tuple[ContactEstimate, RefinedEstimate | None]:
        """One Algorithm 2 step and its refinement: (the engine's estimate, refined).
        deadline_s: a `time.perf_counter()` instant when the refinement must stop
        iterating (`Refinement.__call__`). With `refine_min_s` > 0, when the inference
        leaves less than that before the deadline the refinement does not run (its
        projection and ranking alone take about that long, so starting it would
        overrun the deadline): refined is None, the tracked contacts stay as they
        were."""
        history = self.engine.history
        if self.anchor is not None:  # one period older than at the last step
            self.anchor = self.anchor.aged(self.period_s)
        if self.pair is not None:
            self.pair = (self.pair[0].aged(self.period_s), self.pair[1].aged(self.period_s))
        est = self.engine.step(obs)
        if self.refine_min_s > 0 and deadline_s is not None \
                and time.perf_counter() > deadline_s - self.refine_min_s:
            self.unrefined += 1
            return est, None
        refined = self.refinement(est, obs.q.astype(float), obs.wrench[-1].astype(float),
                                  self.anchor, self.pair, deadline_s,
                                  window=obs.wrench.astype(float),
                                  window_q_first=None if obs.q_first is None
                                  else obs.q_first.astype(float),
                                  innovation=None if obs.base_innovation is None
                                  else obs.base_innovation.astype(float))
        kin = self.refinement.checker.kin
        best = [Anchor.from_base(kin, int(link), point, force, sigma)
                for link, point, force, sigma in zip(
                    refined.best_links, refined.centers_base, refined.best_forces_base,
                    refined.best_force_std_n)]
        if refined.n_contacts == 1:  # as X_hat_Ts: the latest single contact is the history
            self._update_anchor(best[0])
            self.pair = None
        else:
            self.pair, self._pending = (best[0], best[1]), None
            if est.n_contacts == 1:  # physics says dual: this is no history for Algorithm 2
                self.engine.set_history(history)
        return est, refined

    def _update_anchor(self, new: Anchor) -> None:
        """The latest single contact becomes the anchor, unless its force jumped from the
        anchor's (beyond FORCE_JUMP_SIGMAS of what the force prior lets it change; only
        with the force prior on): such a window is most often one in which a second
        contact has just begun, its first milliseconds read as part of the first. It is
        held back (`anchor_holds`) and becomes the anchor only if the next single
        estimate agrees with it (a contact whose force did change)."""
        pending, self._pending = self._pending, None
        if self.anchor is None or not force_jump(self.anchor, new,
                                                  self.refinement.force_prior_n_per_s):
            self.anchor = new
        elif pending is not None and not force_jump(pending, new,
                                                     self.refinement.force_prior_n_per_s):
            self.anchor = new  # confirmed
        else:
            self._pending = new
            self.anchor_holds += 1

    def step(self, obs: Observation, deadline_s: float | None = None) -> ContactEstimate:
        """One step (`refine_step`) as a ContactEstimate of the published cloud: the
        refined cloud and centres, the count after the physics check, labels by the
        nearest centre; p_dual stays the classifier's, and the raw samples' SDF
        distances (link_distance) do not describe this cloud, so they are dropped.
        A step the deadline left unrefined is the engine's estimate, `degraded`."""
        est, refined = self.refine_step(obs, deadline_s)
        if refined is None:  # what it has: the raw samples, marked degraded
            return replace(est, degraded=True)
        return cloud_estimate(est, refined)


def cloud_estimate(est: ContactEstimate, refined: RefinedEstimate) -> ContactEstimate:
    """The ContactEstimate that describes `refined`'s published cloud (see `step`)."""
    cloud, centers = refined.cloud_base, refined.centers_base
    labels = np.argmin(np.linalg.norm(cloud[:, None] - centers[None], axis=2), axis=1)
    return replace(est, samples_base=cloud, n_contacts=refined.n_contacts,
                   centers_base=centers, labels=labels, link_distance=None,
                   latency_ms=est.latency_ms + refined.latency_ms, degraded=refined.degraded)
