"""`cdm eval`: the paper's simulation experiments on fresh held-out scenarios."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from cdm_ros.constants import DDIM_TAIL, FORCE_PRIOR_N_PER_S, N_SAMPLES, PAIR_SEARCH
from cdm_ros.eval.experiments import Evaluator, summary
from cdm_ros.files import shown_path, write_json_atomic
from cdm_ros.inference.refinement import (
    CONFIDENT_DUAL_P,
    DEFAULT_REFINED,
    DEFAULT_REFINED_ANCHORED,
    DEFAULT_REFINED_SINGLE,
    DUAL_GAIN,
    DUAL_RESIDUAL_MIN,
    MAX_REFINED,
    SINGLE_RESIDUAL_MAX,
    SWITCH_COST,
    TRACKED_DUAL_GAIN,
    Refinement,
    count_check_settings,
)
from cdm_ros.inference.second_contact import SEARCH_POINTS
from cdm_ros.sim.world import WORLDS, world_by_name

TRAINING_SEEDS = range(0, 1000)
"""Seeds reserved for training data; evaluation refuses them (held-out by construction)."""


def _lever(parser: argparse.ArgumentParser, flag: str, help: str) -> None:
    """An on / off lever of the refinement, on by default (`levers`, `lever_flags`)."""
    parser.add_argument(flag, choices=("on", "off"), default="on", help=help)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=1000,
                        help="scenario seed (>= 1000: seeds below are for training data)")
    parser.add_argument("--trajectories", type=int, default=200)
    parser.add_argument("--json", type=Path, default=None, help="write the summary here")
    parser.add_argument("--report", type=Path, default=None,
                        help="write a markdown report with figures into this folder")
    parser.add_argument("--models", type=Path, default=None, help="model folder")
    parser.add_argument("--no-pf", action="store_true", help="skip the particle filter")
    parser.add_argument("--ddim-tail", type=parse_tail, default=DDIM_TAIL,
                        help="low-noise DDIM steps after the 10 uniform ones, e.g. 50,20,5 "
                             "(the default); 'none' for the paper's sampler")
    parser.add_argument("--refined-single", type=int, default=DEFAULT_REFINED_SINGLE,
                        help="single-contact candidates refined per inference (default "
                             f"{DEFAULT_REFINED_SINGLE})")
    parser.add_argument("--refined-pairs", type=int, default=DEFAULT_REFINED,
                        help="dual-contact pairs refined per inference without an anchor "
                             f"(default {DEFAULT_REFINED})")
    parser.add_argument("--anchored-pairs", type=int, default=DEFAULT_REFINED_ANCHORED,
                        help="dual-contact pairs refined per inference with contact 1 "
                             f"anchored (default {DEFAULT_REFINED_ANCHORED})")
    # The dual-contact levers (cdm_ros/inference/refinement.py), each on by default.
    parser.add_argument("--force-prior", type=parse_rate, default=FORCE_PRIOR_N_PER_S,
                        help="growth (N/s) of a remembered contact force's std, or 'off' "
                             f"(default {FORCE_PRIOR_N_PER_S:g})")
    parser.add_argument("--search-points", type=int, default=SEARCH_POINTS,
                        help="surface points searched for an anchored second contact, 0 "
                             f"for none (default {SEARCH_POINTS})")
    parser.add_argument("--pair-search", type=int, default=PAIR_SEARCH,
                        help="samples tried as contact 1 of a dual estimate without "
                             f"history, 0 for none (default {PAIR_SEARCH})")
    _lever(parser, "--pushing-first",
           "the pair search ranks pairs whose least-squares forces push "
           "before those that pull (default on)")
    _lever(parser, "--single-search",
           "a single estimate the samples cannot explain searches the "
           "surface for one contact before it is taken to be dual "
           "(default on)")
    _lever(parser, "--line-search",
           "the points where the base wrench's line of action enters "
           "the surface join the single-contact candidates, and those "
           "of the wrench left to contact 2 its starts (default on)")
    _lever(parser, "--edge-normals",
           "a single candidate whose force the cone cuts is scored with "
           "the cones of the faces around it too (default on)")
    _lever(parser, "--spread-cloud",
           "a dual estimate publishes a spread cover of the pairs that "
           "explain the wrench about as well as the best, not the "
           "best-ranked in the samples' places (default on)")
    _lever(parser, "--fixed-point-check",
           "a dual estimate one contact explains at the window's end "
           "stays dual when no single point explains its oldest sample "
           "too (default on)")
    _lever(parser, "--two-instants",
           "without history, a dual estimate in a window that changes "
           "little refines its pairs against the window's oldest and "
           "newest samples and publishes their cover (default on)")
    _lever(parser, "--check-line-entries",
           "the line of action's entries join the samples that check a dual "
           "estimate as single (default on)")
    _lever(parser, "--newest-onset",
           "a single estimate is dual when the base F/T innovation at the "
           "window's newest sample shows a contact the DOB does not show "
           "yet (default on)")
    _lever(parser, "--keep-confident-duals",
           "a dual estimate the classifier is sure of (p_dual >= "
           f"{CONFIDENT_DUAL_P:g}) is not checked as single (default on)")
    _lever(parser, "--cone-select",
           "rank refined candidates by the friction-cone QP (default on)")
    parser.add_argument("--switch-cost", type=float, default=SWITCH_COST,
                        help="cost of a single-contact candidate away from the tracked "
                             f"contact, 0 = off (default {SWITCH_COST:g})")
    _lever(parser, "--window-anchor",
           "without history, contact 1 from the window's oldest sample "
           "when the second begins inside the window (default on)")
    _lever(parser, "--count-check",
           "the residuals check the classifier's contact count (default "
           f"on: single above {SINGLE_RESIDUAL_MAX:g}, or two contacts "
           f"explaining it {1 / DUAL_GAIN:g}x better -> dual; dual explained "
           f"by one contact below {DUAL_RESIDUAL_MIN:g} -> single)")
    _lever(parser, "--count-from-history",
           "the count check uses the tracked contacts: a tracked pair "
           f"stays dual unless two explain it no {1 / TRACKED_DUAL_GAIN:g}x "
           "better than one; a dual window that one contact explains "
           "with a force jumped from the anchor's is refined as dual "
           "(default on; off without --count-check)")
    parser.add_argument("--onset-trajectories", type=int, default=0,
                        help="also this many trajectories whose contact begins after step "
                             "0, scored on the windows in which it begins (key `onset`)")
    parser.add_argument("--worlds", type=parse_worlds, default=(),
                        help="also evaluate in these simulated worlds, comma-separated "
                             f"({', '.join(w for w in WORLDS if w != 'clean')}; key `worlds`)")
    parser.add_argument("--world-trajectories", type=int, default=None,
                        help="trajectories per extra world (default: --trajectories)")
    parser.add_argument("--card", action="store_true",
                        help="record the headline figures in the models' model_card.json "
                             "(key `evaluation`)")


def parse_tail(text: str) -> tuple[int, ...]:
    """'50,20,5' -> (50, 20, 5); 'none' or '' -> ()."""
    if text.strip().lower() in ("", "none"):
        return ()
    try:
        return tuple(int(k) for k in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected e.g. 50,20,5 or none, got {text!r}") from None


def parse_rate(text: str) -> float | None:
    """'10' -> 10.0 (N/s, positive); 'off' -> None."""
    if text.strip().lower() == "off":
        return None
    try:
        rate = float(text)
    except ValueError:
        rate = float("nan")
    if not rate > 0:
        raise argparse.ArgumentTypeError(f"expected a positive rate (N/s) or off, got {text!r}")
    return rate


def levers(args: argparse.Namespace) -> dict:
    """The dual-contact levers of a run, as the JSON's meta records them."""
    return {"force_prior_n_per_s": args.force_prior, "search_points": args.search_points,
            "pair_search": args.pair_search, "pushing_first": args.pushing_first == "on",
            "single_search": args.single_search == "on",
            "line_search": args.line_search == "on",
            "edge_normals": args.edge_normals == "on",
            "spread_cloud": args.spread_cloud == "on",
            "fixed_point_check": args.fixed_point_check == "on",
            "two_instants": args.two_instants == "on",
            "newest_onset": args.newest_onset == "on",
            "check_line_entries": args.check_line_entries == "on",
            "keep_confident_duals": args.keep_confident_duals == "on",
            "cone_select": args.cone_select == "on",
            "count_check": args.count_check == "on",
            "count_from_history": args.count_from_history == "on",
            "window_anchor": args.window_anchor == "on", "switch_cost": args.switch_cost}


def lever_flags(args: argparse.Namespace) -> str:
    """The command-line flags of the levers that differ from the defaults."""
    flags = ""
    if args.force_prior != FORCE_PRIOR_N_PER_S:
        flags += " --force-prior " + ("off" if args.force_prior is None
                                      else f"{args.force_prior:g}")
    if args.search_points != SEARCH_POINTS:
        flags += f" --search-points {args.search_points}"
    if args.pair_search != PAIR_SEARCH:
        flags += f" --pair-search {args.pair_search}"
    if args.switch_cost != SWITCH_COST:
        flags += f" --switch-cost {args.switch_cost:g}"
    for name in ("pushing_first", "single_search", "line_search", "edge_normals",
                 "spread_cloud", "fixed_point_check", "two_instants", "newest_onset",
                 "check_line_entries", "keep_confident_duals", "cone_select",
                 "count_check", "count_from_history", "window_anchor"):
        if getattr(args, name) != "on":
            flags += f" --{name.replace('_', '-')} off"
    return flags


def parse_worlds(text: str) -> tuple[str, ...]:
    """'varying_force,model_error' -> the names, each checked against WORLDS."""
    names = tuple(w for w in (t.strip() for t in text.split(",")) if w)
    for name in names:
        if name not in WORLDS or name == "clean":
            raise argparse.ArgumentTypeError(
                f"unknown world {name!r}; one of {', '.join(w for w in WORLDS if w != 'clean')}")
    return names


WORLD_KEYS = ("table1", "table1_refined", "table3", "crlb", "surface_distance_cm")
"""What the JSON keeps of each extra world's summary (`worlds.<name>.<key>`)."""


def card_entry(result: dict, command: str) -> dict:
    """The model card's `evaluation` section: the headline figures of a `cdm eval`."""
    def rows(table: dict) -> dict:
        return {state: {k: row.get(k) for k in ("n", "m_rmse_cm", "failure_rate_pct",
                                                "n_visible", "m_rmse_visible_cm",
                                                "failure_rate_visible_pct")}
                for state, row in table.items()}

    return {"command": command, "seed": result["meta"]["seed"],
            "trajectories": result["meta"]["trajectories"],
            "table1": rows(result["table1"]), "table1_refined": rows(result["table1_refined"]),
            "surface_distance_cm": result["surface_distance_cm"],
            "table3": result["table3"], "onset": result["onset"],
            "crlb_median_error_ratio": result["crlb"].get("median_error_ratio"),
            "crlb_median_error_ratio_refined": result["crlb"].get("median_error_ratio_refined"),
            "worlds": {name: {k: w[k] for k in ("table1_refined", "table3", "crlb")}
                       for name, w in result.get("worlds", {}).items()}}


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from cdm_ros.inference.engine import CDMEngine
    from cdm_ros.inference.model_files import ModelFileError

    if args.seed in TRAINING_SEEDS:
        raise SystemExit(f"cdm eval: seed {args.seed} is reserved for training data; "
                         "use a seed >= 1000")
    if args.trajectories <= 0:
        raise SystemExit("cdm eval: --trajectories must be positive")
    if args.onset_trajectories < 0:
        raise SystemExit("cdm eval: --onset-trajectories must be >= 0")
    world_trajectories = (args.trajectories if args.world_trajectories is None
                          else args.world_trajectories)
    if world_trajectories <= 0:
        raise SystemExit("cdm eval: --world-trajectories must be positive")
    # A sample starts one single-contact candidate, but pairs combine samples and
    # search points: more pairs than samples is meaningful.
    for flag, value, most in (("--refined-single", args.refined_single, N_SAMPLES),
                              ("--refined-pairs", args.refined_pairs, MAX_REFINED),
                              ("--anchored-pairs", args.anchored_pairs, MAX_REFINED)):
        if not 1 <= value <= most:
            raise SystemExit(f"cdm eval: {flag} must be in 1..{most}")
    try:
        engine = CDMEngine(args.models, seed=args.seed, ddim_tail=args.ddim_tail)
    except ValueError as err:  # a tail the sampler refuses
        raise SystemExit(f"cdm eval: --ddim-tail: {err}") from None
    try:
        nosdf = CDMEngine(args.models, variant="nosdf", seed=args.seed,
                          ddim_tail=args.ddim_tail)
    except ModelFileError as err:
        print(f"cdm eval: no SDF ablation ({err}); surface_distance_cm.without_sdf omitted")
        nosdf = None
    def particle_filter():
        if args.no_pf:
            return None
        from cdm_ros.eval.particle_filter import ContactParticleFilter

        return ContactParticleFilter(seed=args.seed)

    if args.search_points < 0:
        raise SystemExit("cdm eval: --search-points must be >= 0")
    if args.pair_search < 0:
        raise SystemExit("cdm eval: --pair-search must be >= 0")
    if not args.switch_cost >= 0:
        raise SystemExit("cdm eval: --switch-cost must be >= 0")
    refinement = Refinement(m=args.refined_pairs, m_anchored=args.anchored_pairs,
                            m_single=args.refined_single,
                            force_prior_n_per_s=args.force_prior,
                            search_points=args.search_points,
                            pair_search=args.pair_search,
                            pushing_first=args.pushing_first == "on",
                            single_search=args.single_search == "on",
                            line_search=args.line_search == "on",
                            edge_normals=args.edge_normals == "on",
                            spread_cloud=args.spread_cloud == "on",
                            fixed_point_check=args.fixed_point_check == "on",
                            two_instants=args.two_instants == "on",
                            newest_onset=args.newest_onset == "on",
                            check_line_entries=args.check_line_entries == "on",
                            keep_confident_duals=args.keep_confident_duals == "on",
                            cone_select=args.cone_select == "on",
                            window_anchor=args.window_anchor == "on",
                            switch_cost=args.switch_cost,
                            **count_check_settings(args.count_check == "on",
                                                   args.count_from_history == "on"))
    evaluator = Evaluator(engine, nosdf, particle_filter(), refinement)
    t0 = time.time()
    for j in tqdm(range(args.trajectories), desc=f"cdm eval (seed {args.seed})",
                  unit="trajectory"):
        evaluator.run_trajectory(args.seed, j)
    for j in tqdm(range(args.onset_trajectories), desc=f"onsets (seed {args.seed})",
                  unit="trajectory", disable=args.onset_trajectories == 0):
        evaluator.run_onset_trajectory(args.seed, j)
    worlds = {}
    for name in args.worlds:
        # Fresh engines: each world's figures start from the seed, whatever ran before.
        world_eval = Evaluator(CDMEngine(args.models, seed=args.seed, ddim_tail=args.ddim_tail),
                               None, particle_filter(), refinement, world_by_name(name))
        for j in tqdm(range(world_trajectories), desc=f"world {name} (seed {args.seed})",
                      unit="trajectory"):
            world_eval.run_trajectory(args.seed, j)
        worlds[name] = {k: v for k, v in summary(world_eval.results).items() if k in WORLD_KEYS}
        worlds[name]["trajectories"] = world_trajectories
    result = summary(evaluator.results)
    if worlds:
        result["worlds"] = worlds
    result["meta"] = {"seed": args.seed, "trajectories": args.trajectories,
                      "seconds": round(time.time() - t0, 1),
                      "models": shown_path(engine.files.folder),
                      "ddim_timesteps": [int(k) for k in engine.sampler.timesteps()],
                      "refined_single": args.refined_single,
                      "refined_pairs": args.refined_pairs,
                      "anchored_pairs": args.anchored_pairs,
                      "levers": levers(args),
                      "onset_trajectories": args.onset_trajectories,
                      "worlds": list(args.worlds),
                      "model_card": engine.files.card.get("dataset", {})}
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    if args.card:
        card_path = engine.files.folder / "model_card.json"
        card = json.loads(card_path.read_text())
        command = f"cdm eval --seed {args.seed} --trajectories {args.trajectories}"
        if args.ddim_tail != DDIM_TAIL:
            command += " --ddim-tail " + (",".join(map(str, args.ddim_tail)) or "none")
        if args.refined_single != DEFAULT_REFINED_SINGLE:
            command += f" --refined-single {args.refined_single}"
        if args.refined_pairs != DEFAULT_REFINED:
            command += f" --refined-pairs {args.refined_pairs}"
        if args.anchored_pairs != DEFAULT_REFINED_ANCHORED:
            command += f" --anchored-pairs {args.anchored_pairs}"
        command += lever_flags(args)
        if args.onset_trajectories:
            command += f" --onset-trajectories {args.onset_trajectories}"
        if args.worlds:
            command += " --worlds " + ",".join(args.worlds)
            if args.world_trajectories is not None:
                command += f" --world-trajectories {args.world_trajectories}"
        card["evaluation"] = card_entry(result, command)
        write_json_atomic(card_path, card, sort_keys=False)
        print(f"model card: {card_path} (evaluation)")
    if args.report:
        from cdm_ros.eval.report import write_report

        path = write_report(args.report, result, evaluator.results)
        print(f"report: {path}")
    return 0
