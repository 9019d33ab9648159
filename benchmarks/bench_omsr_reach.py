"""Benchmark ``omsr_reach`` (issue 3): simulated seconds per wall second of the Sec. III-B run.

The whole 50-point experiment of ``vitreo omsr reach`` (20-pose start-up registration and
identification, open loop, closed loop; 1 kHz drives and controller, 60 Hz microscope), seed 0:
``real_time_factor`` = simulated time / wall time; goal >= 100. ``cpu_real_time_factor`` uses the
process's CPU time instead (less sensitive to the other jobs on a shared machine; informative
only, the goal is on wall time). ``--quick``: 10 points. The plant's drives are compiled (numba):
the one-time load of the compiled kernel (``jit_warm_up_s``, about 0.3 s from numba's cache) is
done before the clocks start and reported separately.

Peer in the same run: the same experiment with the quiescent shortcut disabled (every 1 kHz tick
stepped one by one; the results are bit-identical, see ``tests/test_omsr_reach.py``):
``peer_real_time_factor`` and the ratio ours / peer.

Run: ``vitreo bench --only omsr_reach --json benchmarks/results/omsr_reach.json``. The machine is
shared: absolute figures vary with its load; the ratio is the comparable number.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from vitreo.experiments import omsr_reach
from vitreo.experiments.omsr_reach import ReachConfig, run_reach
from vitreo.sim import omsr_drives_kernel

NAME = "omsr_reach"
GOAL_REAL_TIME_FACTOR = 100.0


def _timed(cfg: ReachConfig, skip: bool) -> tuple[float, float, float]:
    orig = omsr_reach._World.__init__

    def init(self, *a, **k):  # type: ignore[no-untyped-def]
        orig(self, *a, **k)
        self.skip_quiescent = skip

    omsr_reach._World.__init__ = init  # type: ignore[method-assign]
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        res = run_reach(cfg, np.random.default_rng(0))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        omsr_reach._World.__init__ = orig  # type: ignore[method-assign]
    return res.simulated_s, wall, cpu


def run(quick: bool) -> dict[str, Any]:
    cfg = ReachConfig(points=10 if quick else 50)
    jit_s = omsr_drives_kernel.warm_up()  # one-time load of the compiled drives, not timed
    sim, wall, cpu = _timed(cfg, True)
    psim, pwall, _ = _timed(cfg, False)
    rtf, prtf = sim / wall, psim / pwall
    return {
        "points": cfg.points,
        "simulated_s": sim,
        "wall_s": wall,
        "real_time_factor": rtf,
        "jit_warm_up_s": jit_s,
        "cpu_real_time_factor": sim / cpu,
        "peer_real_time_factor": prtf,
        "ratio_ours_over_peer": rtf / prtf,
        "goal_real_time_factor": GOAL_REAL_TIME_FACTOR,
        "meets_goal": rtf >= GOAL_REAL_TIME_FACTOR,
    }
