"""What the fair setting costs: two stores of one suite, one run under the scenarios' own
setting (the paper's rule, the clearance about the estimate) and one under
``--safety-rule viable --clearance-model chance``, paired seed by seed (a seed gives the
same truth and noise draws in both), each scenario at its last step.

    python docs/scripts/fair_cost.py PAPER_STORE FAIR_STORE

Per cell (scenario, planner, horizon): the MSE in each store with its 95% interval and
the runs that went inside d_min of the true target by the last step, and the fair
setting's MSE minus the paper setting's with its 95% paired t interval (``*`` where it
excludes 0), over the seeds both stores have; Markdown on stdout.
"""

import sys

import pandas as pd

from compare.report.metrics import CELL, paired_mean
from compare.report.reading import read_results


def last_steps(results):
    """The rows of each scenario's last step, and the same step's metrics."""
    runs, metrics = results.runs, results.metrics
    last = runs.groupby("scenario")["step"].transform("max")
    runs = runs[runs["step"] == last]
    last_m = metrics.groupby("scenario")["step"].transform("max")
    return runs, metrics[metrics["step"] == last_m]


def number(x) -> str:
    return f"{x:.3g}" if abs(x) < 1e5 else f"{x:.2e}"


def cell_text(row) -> str:
    runs_inside = round(row["breach_rate_true"] * row["n"])
    return f"{number(row['mse'])} [{number(row['mse_lo'])}, {number(row['mse_hi'])}] ({runs_inside}/{row['n']})"


def main(paper_root, fair_root) -> None:
    paper_runs, paper_m = last_steps(read_results(paper_root))
    fair_runs, fair_m = last_steps(read_results(fair_root))
    base = paper_runs[CELL + ["seed", "sq_err"]].rename(columns={"sq_err": "_base"})
    paired = fair_runs[CELL + ["seed", "sq_err"]].merge(base, on=CELL + ["seed"], how="inner")
    diff = paired_mean(paired, CELL)[CELL + ["diff", "diff_lo", "diff_hi", "_n", "_base_mse"]]
    diff = diff.rename(columns={"diff": "cost", "diff_lo": "cost_lo", "diff_hi": "cost_hi"})
    columns = CELL + ["n", "mse", "mse_lo", "mse_hi", "breach_rate_true"]
    paper_m, fair_m = paper_m[columns], fair_m[columns]
    table = diff.merge(paper_m, on=CELL).merge(fair_m, on=CELL, suffixes=("_paper", "_fair"))
    for scenario, rows in table.groupby("scenario", sort=False):
        print(f"\n### {scenario} (k = {rows['step'].iloc[0]})\n")
        print("| planner | H | paper setting: MSE [95% CI] (runs inside d_min) | fair: MSE [95% CI] (runs inside d_min) "
              "| fair - paper [95% paired CI] (m²) | pairs | change |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        for _, r in rows.iterrows():
            paper = {k[:-6]: v for k, v in r.items() if k.endswith("_paper")}
            fair = {k[:-5]: v for k, v in r.items() if k.endswith("_fair")}
            mark = "*" if r["cost_lo"] > 0 or r["cost_hi"] < 0 else ""
            horizon = "" if pd.isna(r["horizon"]) else int(r["horizon"])
            change = r["cost"] / r["_base_mse"] * 100 if r["_base_mse"] else float("nan")
            print(f"| {r['planner']} | {horizon} | {cell_text(paper)} | {cell_text(fair)} | {number(r['cost'])} "
                  f"[{number(r['cost_lo'])}, {number(r['cost_hi'])}]{mark} | {r['_n']} | {change:+.3g}% |")


if __name__ == "__main__":
    main(*sys.argv[1:3])
