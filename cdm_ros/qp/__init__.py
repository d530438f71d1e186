"""The QP of eq. (2) with the friction cone, and the paper's QP metrics.

- `checker`: QPChecker.solve / check / score_single -> QPResult, SingleScores
- `friction_cone`: the inscribed friction pyramid (edges and facets)
- `exact`: closed-form batch solver of single-contact QPs
- `pair`: the exact batched two-contact QP with one contact fixed
- `projection`: candidates onto the nearest link surface, with normals
- `scoring`: a CDM output's clusters, best samples, M-RMSE and C-RMSE
The contact Jacobians A_i(q, r_i) of eq. (1) are `cdm_ros.robot.contact_wrench`'s; the
"qp" section of `cdm bench` is `cdm_ros.bench.qp`.
"""
