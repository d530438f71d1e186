"""The QP of eq. (2) with the friction cone, and the paper's QP metrics.

- `checker`: QPChecker.solve / check / score_single -> QPResult, SingleScores
- `friction_cone`: the inscribed friction pyramid (edges and facets)
- `wrench`: A_i(q, r_i) of eq. (1), fast (equal to robot.contact_wrench)
- `exact`: closed-form batch solver of single-contact QPs
- `projection`: candidates onto the nearest link surface, with normals
- `scoring`: a CDM output's clusters, best samples, M-RMSE and C-RMSE
- `bench`: the "qp" section of `cdm bench`
"""
