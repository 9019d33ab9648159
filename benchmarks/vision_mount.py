"""Offline check: how well the camera pose the tool model is drawn through must be known.

Not a ``bench_*`` benchmark (nothing is timed). Runs the rendered reach experiment
(:func:`vitreo.experiments.omsr_reach.run_reach`, ``--points`` targets) with the mount's drawing
off by ``mount_sigma`` and one or two registration passes, and prints the closed loop's true mean
error and the identified tool length for each setting (docs/vision.md quotes them).

    .venv/bin/python benchmarks/vision_mount.py [--seed 0] [--points 20] [--json FILE]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from vitreo.experiments.omsr_reach import ReachConfig, run_reach

#: (mount_sigma (deg, mm), registration passes)
SETTINGS = (((0.0, 0.0), 1), ((0.5, 0.5), 1), ((0.5, 0.5), 2), ((1.0, 1.0), 2))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--points", type=int, default=20)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    rows = []
    for sigma, passes in SETTINGS:
        cfg = ReachConfig(points=a.points, mount_sigma=sigma, model_registration_passes=passes)
        j = run_reach(cfg, np.random.default_rng(a.seed), "rendered").to_json()
        row = {
            "mount_sigma": list(sigma),
            "passes": passes,
            "closed_loop_truth_um": j["closed_loop"]["ground_truth_mean_abs_error_um"],
            "tool_length_um": j["identified"]["tool_length_um"],
            "true_tool_length_um": j["identified"]["true_tool_length_um"],
        }
        rows.append(row)
        e = row["closed_loop_truth_um"]
        print(
            f"mount {sigma} deg/mm, {passes} pass(es): closed loop x/y/z "
            f"{e['x']:.2f}/{e['y']:.2f}/{e['z']:.2f} um, tool length "
            f"{row['tool_length_um']:.1f} um (true {row['true_tool_length_um']:.1f})",
            flush=True,
        )
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"seed": a.seed, "points": a.points, "settings": rows}, f, indent=1)


if __name__ == "__main__":
    main()
