"""`cdm eval` on a handful of held-out trajectories writes every key of its report."""

from __future__ import annotations

import argparse
import json

import pytest

from cdm_ros.cli import main
from cdm_ros.constants import DDIM_TAIL, FORCE_PRIOR_N_PER_S, PAIR_SEARCH
from cdm_ros.eval.cli import parse_rate, parse_tail
from cdm_ros.inference.refinement import (
    DEFAULT_REFINED,
    DEFAULT_REFINED_ANCHORED,
    DEFAULT_REFINED_SINGLE,
    SWITCH_COST,
)
from cdm_ros.inference.second_contact import SEARCH_POINTS

STATES = ("single", "trans_dual", "steady_dual")
TABLE1_KEYS = ("n", "m_rmse_cm", "failure_rate_pct", "qp_error", "jts_error",
               "base_f_error", "base_t_error", "n_visible", "m_rmse_visible_cm",
               "failure_rate_visible_pct")
TABLE3_KEYS = ("n", "m_rmse_cm", "c_rmse_1_cm", "c_rmse_2_cm", "ambiguous_1", "ambiguous_2",
               "c_rmse_1_identifiable_cm", "c_rmse_2_identifiable_cm", "dual")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    assert main(["eval", "--seed", "1001", "--trajectories", "3", "--onset-trajectories", "2",
                 "--worlds", "sensor_offsets", "--world-trajectories", "2",
                 "--json", str(out / "eval.json"), "--report", str(out / "report")]) == 0
    return out, json.loads((out / "eval.json").read_text())


def test_every_json_key_is_present(report):
    _, result = report
    for table in ("table1", "table1_refined"):
        for state in STATES:
            row = result[table][state]
            assert row["n"] == 0 or set(TABLE1_KEYS) <= set(row), (table, state)
            assert row["n"] == 0 or 0 <= row["coverage_1cm_pct"] <= 100
            if table == "table1_refined" and row["n"]:
                assert row["qp_error_published_median"] >= 0
    assert set(result["surface_distance_cm"]) == {"with_sdf", "without_sdf", "published"}
    assert result["surface_distance_cm"]["with_sdf"] > 0
    # the published cloud lies on the links (projected onto its SDF-nearest link)
    assert result["surface_distance_cm"]["published"] < 1e-6
    for method in ("cdm_his", "cdm_null", "pf", "cdm_his_refined"):
        assert set(TABLE3_KEYS) <= set(result["table3"][method]), method
        assert result["table3"][method]["n"] == 3
    assert {"p50", "p99"} <= set(result["latency_ms"])
    assert {"p50", "p99"} <= set(result["latency_refined_ms"])
    assert {"median_bound_cm", "median_error_ratio", "median_error_ratio_refined"} <= set(
        result["crlb"])


def test_report_has_tables_and_figures(report):
    out, _ = report
    text = (out / "report" / "report.md").read_text()
    assert "Table I" in text and "Table III" in text and "Contact onsets" in text
    assert "| sensor_offsets | 2 |" in text
    for png in ("exp1_samples.png", "exp3_history.png", "errors.png"):
        assert (out / "report" / png).stat().st_size > 10_000


def test_onset_windows_are_scored_apart(report):
    """Every onset trajectory holds at least one window in which its contact begins
    (strides <= 45 steps, a window spans 60)."""
    _, result = report
    onset = result["onset"]
    assert onset["n"] >= 2 and result["meta"]["onset_trajectories"] == 2
    assert onset["m_rmse_cm"] > 0 and onset["m_rmse_refined_cm"] > 0
    assert 0 <= onset["failure_rate_pct"] <= 100


def test_meta_records_the_sampler_and_refinement_settings(report):
    _, result = report
    assert result["meta"]["ddim_timesteps"] == [*range(1000, 0, -100), *DDIM_TAIL]
    assert result["meta"]["refined_single"] == DEFAULT_REFINED_SINGLE
    assert result["meta"]["refined_pairs"] == DEFAULT_REFINED
    assert result["meta"]["anchored_pairs"] == DEFAULT_REFINED_ANCHORED
    assert result["meta"]["levers"] == {
        "force_prior_n_per_s": FORCE_PRIOR_N_PER_S, "search_points": SEARCH_POINTS,
        "pair_search": PAIR_SEARCH, "pushing_first": True, "single_search": True,
        "line_search": True, "edge_normals": True, "spread_cloud": True,
        "fixed_point_check": True, "two_instants": True, "newest_onset": True,
        "check_line_entries": True, "keep_confident_duals": True,
        "cone_select": True, "count_check": True, "count_from_history": True,
        "window_anchor": True, "switch_cost": SWITCH_COST}


def test_lever_flags_turn_each_lever_off_and_name_it_in_the_command():
    from cdm_ros.eval.cli import add_arguments, lever_flags, levers

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--force-prior", "off", "--search-points", "0",
                              "--pair-search", "0", "--pushing-first", "off",
                              "--single-search", "off", "--line-search", "off",
                              "--edge-normals", "off", "--spread-cloud", "off",
                              "--fixed-point-check", "off",
                              "--two-instants", "off", "--newest-onset", "off",
                              "--check-line-entries", "off",
                              "--keep-confident-duals", "off",
                              "--cone-select", "off",
                              "--count-check", "off",
                              "--count-from-history", "off",
                              "--window-anchor", "off",
                              "--switch-cost", "0"])
    assert levers(args) == {"force_prior_n_per_s": None, "search_points": 0,
                            "pair_search": 0, "pushing_first": False,
                            "single_search": False, "line_search": False,
                            "edge_normals": False, "spread_cloud": False,
                            "fixed_point_check": False, "two_instants": False,
                            "newest_onset": False, "check_line_entries": False,
                            "keep_confident_duals": False,
                            "cone_select": False,
                            "count_check": False, "count_from_history": False,
                            "window_anchor": False, "switch_cost": 0.0}
    assert lever_flags(args) == (" --force-prior off --search-points 0 --pair-search 0"
                                 " --switch-cost 0 --pushing-first off --single-search off"
                                 " --line-search off --edge-normals off"
                                 " --spread-cloud off --fixed-point-check off"
                                 " --two-instants off --newest-onset off"
                                 " --check-line-entries off"
                                 " --keep-confident-duals off --cone-select off"
                                 " --count-check off --count-from-history off"
                                 " --window-anchor off")
    assert lever_flags(parser.parse_args([])) == ""
    assert parse_rate("20") == 20.0 and parse_rate("off") is None
    for bad in ("0", "-1", "fast"):
        with pytest.raises(argparse.ArgumentTypeError, match="positive rate"):
            parse_rate(bad)


@pytest.mark.parametrize("flag, most", [("--refined-single", 64), ("--refined-pairs", 256),
                                        ("--anchored-pairs", 256)])
def test_refined_counts_out_of_range_are_refused(flag, most):
    for bad in ("0", str(most + 1)):
        with pytest.raises(SystemExit, match=rf"{flag} must be in 1\.\.{most}"):
            main(["eval", "--seed", "1001", "--trajectories", "1", flag, bad])


def test_ddim_tail_option_parses_and_refuses_bad_tails(tmp_path):
    assert parse_tail("50,20,5") == (50, 20, 5)
    assert parse_tail("none") == () and parse_tail("") == ()
    with pytest.raises(SystemExit):  # argparse: not integers
        main(["eval", "--seed", "1001", "--trajectories", "1", "--ddim-tail", "5;2"])
    with pytest.raises(SystemExit, match="--ddim-tail: tail must descend"):
        main(["eval", "--seed", "1001", "--trajectories", "1", "--ddim-tail", "20,50"])


def test_training_seeds_are_refused():
    with pytest.raises(SystemExit, match="reserved for training"):
        main(["eval", "--seed", "0", "--trajectories", "1"])


def test_card_flag_records_the_figures_in_the_model_card_and_keeps_the_rest(tmp_path):
    import shutil

    from cdm_ros.inference.model_files import default_model_dir

    models = tmp_path / "models"
    shutil.copytree(default_model_dir(), models)
    before = json.loads((models / "model_card.json").read_text())
    assert main(["eval", "--seed", "1002", "--trajectories", "1", "--no-pf", "--models",
                 str(models), "--card", "--json", str(tmp_path / "e.json")]) == 0
    card = json.loads((models / "model_card.json").read_text())
    result = json.loads((tmp_path / "e.json").read_text())
    evaluation = card.pop("evaluation")
    before.pop("evaluation", None)
    assert card == before
    assert evaluation["command"] == "cdm eval --seed 1002 --trajectories 1"
    assert evaluation["onset"] == result["onset"] and result["onset"]["n"] == 0
    for state in STATES:
        assert evaluation["table1"][state]["m_rmse_cm"] == result["table1"][state].get(
            "m_rmse_cm")
    assert evaluation["surface_distance_cm"] == result["surface_distance_cm"]


def test_onset_figures_do_not_depend_on_what_ran_before() -> None:
    from cdm_ros.eval.experiments import Evaluator, summary
    from cdm_ros.inference.engine import CDMEngine

    def onsets(main_trajectories: int) -> dict:
        evaluator = Evaluator(CDMEngine(seed=0), None)
        for j in range(main_trajectories):
            evaluator.run_trajectory(1003, j)
        state = evaluator.engine.rng.bit_generator.state
        evaluator.run_onset_trajectory(1003, 0)
        assert evaluator.engine.rng.bit_generator.state == state  # main stream restored
        return summary(evaluator.results)["onset"]

    assert onsets(0) == onsets(1)


def test_an_extra_world_has_its_own_tables(report):
    _, result = report
    world = result["worlds"]["sensor_offsets"]
    assert world["trajectories"] == 2 and result["meta"]["worlds"] == ["sensor_offsets"]
    for method in ("cdm_his", "cdm_null", "pf", "cdm_his_refined"):
        assert world["table3"][method]["n"] == 2, method
    assert sum(world["table1_refined"][s]["n"] for s in STATES) > 0
    assert "median_error_ratio_refined" in world["crlb"]


def test_an_unknown_world_is_refused_in_one_line(capsys):
    with pytest.raises(SystemExit):
        main(["eval", "--seed", "1001", "--trajectories", "1", "--worlds", "windy"])
    assert "unknown world 'windy'" in capsys.readouterr().err
