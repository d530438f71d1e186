"""`python -m cdm_ros.eval.pf_cli`: the particle filter baseline alone, on simulated
single- and dual-contact trajectories (`pf_harness.evaluate`), printed per case."""

from __future__ import annotations

import argparse

from cdm_ros.constants import SECOND_CONTACT_STEP
from cdm_ros.eval.particle_filter import DEFAULT_N_PARTICLES
from cdm_ros.eval.pf_harness import evaluate


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description="The particle filter baseline on simulated trajectories.")
    parser.add_argument("--single", type=int, default=30)
    parser.add_argument("--dual", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--particles", type=int, default=DEFAULT_N_PARTICLES)
    args = parser.parse_args(argv)
    res = evaluate(args.single, args.dual, args.seed, args.particles)
    for name in ("single", "dual"):
        r = res[name]
        print(f"{name}: {r['trajectories']} trajectories, M-RMSE median "
              f"{r['m_rmse_cm_median']:.2f} cm, mean {r['m_rmse_cm_mean']:.2f} cm, "
              f"max {r['m_rmse_cm_max']:.2f} cm; "
              f"C-RMSE median {r['c_rmse_cm_median']} cm, mean {r['c_rmse_cm_mean']} cm; "
              f"n_c correct {r['n_c_correct']}/{r['trajectories']}; second set before "
              f"step {SECOND_CONTACT_STEP}: {r['second_set_started_before_150']}; "
              f"first start steps {r['first_start_step']}")
    for key in ("update_ms", "update_ms_one_set", "update_ms_two_sets"):
        u = res[key]
        print(f"{key}: median {u['median']:.1f} ms, mean {u['mean']:.1f} ms, "
              f"p95 {u['p95']:.1f} ms over {u['n']} updates")


if __name__ == "__main__":
    main()
