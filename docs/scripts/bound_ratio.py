"""The empirical MSE against the posterior CRLB, per scenario and planner, for docs/suites.md:

    python docs/scripts/bound_ratio.py DIR [--steps 0,5,20,40]

Reads DIR/metrics.csv (written by ``aoa-compare run``) and prints a Markdown table of
the MSE, the mean posterior CRLB and their ratio at each step asked for that a
scenario reaches (its last step always).  A ratio below 1 says the bound does not
bound that MSE: with the filter's prior mean fixed it need not (docs/deviations.md,
deviation 16).
"""

import argparse
from pathlib import Path

import pandas as pd


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("folder")
    parser.add_argument("--steps", default="0,5,20,40")
    args = parser.parse_args()
    metrics = pd.read_csv(Path(args.folder) / "metrics.csv")
    wanted = {int(k) for k in args.steps.split(",")}
    print("| scenario | planner | k | seeds | MSE (m²) | posterior CRLB (m²) | MSE / CRLB |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for (scenario, planner), cell in metrics.groupby(["scenario", "planner"], sort=False):
        steps = sorted(wanted & set(cell["step"])) + [int(cell["step"].max())]
        for k in dict.fromkeys(steps):
            row = cell[cell["step"] == k].iloc[0]
            print(f"| {scenario} | {planner} | {k} | {int(row['n'])} | {row['mse']:.4g} | {row['crlb']:.4g} "
                  f"| {row['mse_over_crlb']:.2f} |")


if __name__ == "__main__":
    main()
