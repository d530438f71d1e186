"""`cdm eval --report DIR`: a markdown report with the tables and PNG figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cdm_ros.constants import CONTACT_STATES
from cdm_ros.eval.experiments import Results
from cdm_ros.eval.plots import draw_points, draw_robot, plt

PAPER_TABLE1 = {  # M-RMSE cm, failure %, QP error, JTS, base F, base T (paper, Table I)
    "single": (0.32, 0.15, 0.39, 0.29, 0.12, 0.20),
    "trans_dual": (0.76, 0.00, 0.59, 0.44, 0.18, 0.30),
    "steady_dual": (1.14, 1.83, 0.99, 0.70, 0.33, 0.49),
}
PAPER_TABLE3 = {"cdm_his": (0.62, 1.63, 2.53), "cdm_null": (1.33, 3.89, 6.09),
                "pf": (1.08, None, None)}
TABLE1_KEYS = ("m_rmse_cm", "failure_rate_pct", "qp_error", "jts_error", "base_f_error",
               "base_t_error")


def _f(v, digits: int = 2) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _table1_md(t: dict, refined: dict) -> list[str]:
    lines = ["| state | n | M-RMSE (cm) | refined | paper | failure (%) | paper | QP error | "
             "JTS (N·m) | base F (N) | base T (N·m) | QP error published, mean / median | "
             "coverage 1 cm raw / refined (%) |", "|" + "---|" * 13]
    for s in CONTACT_STATES:
        row, ref, paper = t.get(s, {}), refined.get(s, {}), PAPER_TABLE1[s]
        lines.append(
            f"| {s} | {row.get('n', 0)} | {_f(row.get('m_rmse_cm'))} | "
            f"{_f(ref.get('m_rmse_cm'))} | {paper[0]} | {_f(row.get('failure_rate_pct'))} | "
            f"{paper[1]} | {_f(row.get('qp_error'))} | {_f(row.get('jts_error'))} | "
            f"{_f(row.get('base_f_error'))} | {_f(row.get('base_t_error'))} | "
            f"{_f(ref.get('qp_error_published'))} / {_f(ref.get('qp_error_published_median'))} | "
            f"{_f(row.get('coverage_1cm_pct'), 1)} / {_f(ref.get('coverage_1cm_pct'), 1)} |")
    lines += ["", "The windows whose every contact the DOB has seen (`cdm_ros.eval.visibility`: "
              "a contact begun a sample or two before the window's end is not in the "
              "observation yet):", "",
              "| state | visible / n | M-RMSE raw / refined (cm) | "
              "failure raw / refined (%) |", "|" + "---|" * 4]
    for s in CONTACT_STATES:
        row, ref = t.get(s, {}), refined.get(s, {})
        lines.append(
            f"| {s} | {row.get('n_visible', '–')} / {row.get('n', 0)} | "
            f"{_f(row.get('m_rmse_visible_cm'))} / {_f(ref.get('m_rmse_visible_cm'))} | "
            f"{_f(row.get('failure_rate_visible_pct'))} / "
            f"{_f(ref.get('failure_rate_visible_pct'))} |")
    return lines


def _table3_md(t: dict) -> list[str]:
    lines = ["| method | n | M-RMSE (cm) | C-RMSE-1 (cm) | C-RMSE-2 (cm) | "
             "C-RMSE-1 / -2, identifiable contacts (cm) | paper M / C1 / C2 |",
             "|" + "---|" * 7]
    for name in ("cdm_his", "cdm_his_refined", "cdm_null", "pf"):
        if name not in t:
            continue
        row, paper = t[name], PAPER_TABLE3.get(name)
        paper_txt = " / ".join(_f(v) for v in paper) if paper else "–"
        ident = (f"{_f(row.get('c_rmse_1_identifiable_cm'))} / "
                 f"{_f(row.get('c_rmse_2_identifiable_cm'))}")
        lines.append(f"| {name} | {row['n']} | {_f(row['m_rmse_cm'])} | "
                     f"{_f(row['c_rmse_1_cm'])} | {_f(row['c_rmse_2_cm'])} | {ident} | "
                     f"{paper_txt} |")
    if t:
        row = next(iter(t.values()))
        n, dual = row.get("n", 0), row.get("dual", 0)
        lines += ["", f"Identifiable: the true contacts that no other place explains as "
                  f"well (contact 1: {n - row.get('ambiguous_1', 0)} of {n}, contact 2: "
                  f"{dual - row.get('ambiguous_2', 0)} of the {dual} dual trajectories; "
                  f"the others have a rival on their force's line of action, "
                  f"`rival_contacts`)."]
    return lines


def _example_figure(results: Results, path: Path) -> None:
    fig = plt.figure(figsize=(15, 5))
    for i, state in enumerate(CONTACT_STATES):
        ax = fig.add_subplot(1, 3, i + 1, projection="3d")
        if state in results.examples:
            win, est, refined = results.examples[state]
            draw_robot(ax, win.q, alpha=0.12)
            draw_points(ax, est.samples_base, "tab:green", "CDM samples", 6)
            draw_points(ax, refined.samples_base, "tab:blue", "refined candidates", 10)
            draw_points(ax, win.points, "tab:red", "true contact", 80, "*")
        ax.set_title(state)
        ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _history_figure(results: Results, path: Path) -> None:
    if "table3" not in results.examples:
        return
    last, _, outputs = results.examples["table3"]
    fig = plt.figure(figsize=(10, 5))
    for i, name in enumerate(("cdm_his", "cdm_null")):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        draw_robot(ax, last.q, alpha=0.12)
        draw_points(ax, outputs[name], "tab:green", name, 6)
        if "pf" in outputs:
            draw_points(ax, outputs["pf"], "tab:orange", "PF", 40, "^")
        draw_points(ax, last.points, "tab:red", "true contacts", 80, "*")
        ax.set_title(f"{name} at 300 ms")
        ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _error_histograms(results: Results, path: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.5))
    for ax, state in zip(axes, CONTACT_STATES):
        raw = np.asarray(results.table1.get(state, {}).get("m_rmse", [])) * 100
        ref = np.asarray(results.table1_refined.get(state, {}).get("m_rmse", [])) * 100
        bins = np.logspace(-2, 1.5, 40)
        ax.hist(raw, bins=bins, alpha=0.6, label="CDM")
        ax.hist(ref, bins=bins, alpha=0.6, label="CDM + refinement")
        ax.set_xscale("log")
        ax.set_xlabel("M-RMSE (cm)")
        ax.set_title(state)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _onset_md(onset: dict, trajectories: int | None) -> list[str]:
    """The onset experiment's paragraph (beyond the paper), or nothing if it did not run."""
    if not onset.get("n"):
        return []
    return ["## Contact onsets (beyond the paper)", "",
            f"{onset['n']} windows in which the contact begins, from {trajectories} "
            "trajectories whose contact 1 starts at a step in 1-60: M-RMSE "
            f"{_f(onset['m_rmse_cm'])} cm raw, {_f(onset['m_rmse_refined_cm'])} cm refined; "
            f"classifier failure {_f(onset['failure_rate_pct'])} %.", ""]


def _t3_cells(row: dict) -> str:
    return " / ".join(_f(row.get(k)) for k in ("m_rmse_cm", "c_rmse_1_cm", "c_rmse_2_cm"))


def _worlds_md(summary: dict) -> list[str]:
    """One row per world (the clean one first): refined Table I M-RMSE per state, Table
    III of what cdm_node publishes and of the PF, the refined CRLB ratio."""
    worlds = summary.get("worlds")
    if not worlds:
        return []
    lines = ["## Worlds with a real robot's gaps (beyond the paper)", "",
             "Estimators unchanged (nominal URDF, the simulator's noise model); "
             "`cdm_ros/sim/world.py` says what each world adds.", "",
             "| world | trajectories | refined M-RMSE single / trans / steady (cm) | "
             "CDM-his-refined M / C1 / C2 (cm) | PF M / C1 / C2 (cm) | CRLB ratio refined |",
             "|---|---|---|---|---|---|"]
    rows = [("clean", {**summary, "trajectories": summary.get("meta", {}).get("trajectories")}),
            *worlds.items()]
    for name, w in rows:
        t1, t3 = w["table1_refined"], w["table3"]
        m = " / ".join(_f(t1[s].get("m_rmse_cm")) for s in ("single", "trans_dual",
                                                            "steady_dual"))
        his, pf = (_t3_cells(t3.get(key, {})) for key in ("cdm_his_refined", "pf"))
        lines.append(f"| {name} | {w.get('trajectories')} | {m} | {his} | {pf} | "
                     f"{_f(w['crlb'].get('median_error_ratio_refined'))} |")
    return [*lines, ""]


def write_report(folder: Path, summary: dict, results: Results) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _example_figure(results, folder / "exp1_samples.png")
    _history_figure(results, folder / "exp3_history.png")
    _error_histograms(results, folder / "errors.png")
    meta = summary.get("meta", {})
    lat, lat_r, crlb = summary["latency_ms"], summary["latency_refined_ms"], summary["crlb"]
    sd = summary["surface_distance_cm"]
    lines = [
        "# CDM evaluation report", "",
        f"Held-out scenarios: seed {meta.get('seed')}, {meta.get('trajectories')} "
        f"trajectories ({meta.get('seconds')} s). Models: `{meta.get('models')}`.", "",
        "## Experiment #1: null-conditioning, per contact state (Table I)", "",
        *_table1_md(summary["table1"], summary["table1_refined"]), "",
        "QP errors score the k-means centres of the (unrefined) samples, the paper's "
        "definition; \"published\" scores the centres cdm_node publishes (the best refined "
        "candidate, its markers). Coverage: windows in which every true contact has a "
        "sample within 1 cm.", "",
        "![samples](exp1_samples.png)", "", "![errors](errors.png)", "",
        "## Experiment #2: SDF conditioning", "",
        f"Mean distance of the samples to the robot surface: {_f(sd.get('with_sdf'), 3)} cm "
        f"with SDF, {_f(sd.get('without_sdf'), 3)} cm without (paper: 0.29 / 0.89 cm); "
        f"the published (refined) cloud: {_f(sd.get('published'), 3)} cm.", "",
        "## Experiment #3: historical conditioning (Table III), last window", "",
        *_table3_md(summary["table3"]), "", "![history](exp3_history.png)", "",
        *_onset_md(summary.get("onset", {}), meta.get("onset_trajectories")),
        *_worlds_md(summary),
        "## Inference time and the physical limit", "",
        f"- CDM inference: p50 {_f(lat['p50'])} ms, p99 {_f(lat['p99'])} ms; with "
        f"refinement p50 {_f(lat_r['p50'])} ms, p99 {_f(lat_r['p99'])} ms.",
        f"- Cramér–Rao bound on single-contact location ({crlb['n']} windows): median "
        f"{_f(crlb['median_bound_cm'], 3)} cm; median C-RMSE / bound: CDM "
        f"{_f(crlb['median_error_ratio'])}, refined {_f(crlb['median_error_ratio_refined'])}.",
        "",
    ]
    path = folder / "report.md"
    path.write_text("\n".join(lines))
    return path
