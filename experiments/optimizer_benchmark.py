"""Optimiser benchmark: ``dctctrl run optimizer_benchmark [--quick]``.

Times, in one run on this machine, what a solve of the line-pressure OCP costs:

* one shooting without derivatives (the simulator to lock-up) and one with the
  exact event sensitivities, at constant 5 MPa's engagement time;
* every solve of the front over the constant baselines' engagement times
  (``dctctrl optimize``'s default), with the solver's iterations, and their median;
* the ratio of the median solve to the 60 s solve-time target;
* the two NLP methods from the same start (the constant of 5 MPa's time): the trust
  region and IPOPT with a limited-memory Hessian, their wall times, iterations and
  clonk, and the ratio of the times.

Quick mode: one bound (constant 5 MPa's time), 6 knots, 2 iterations of each method.
Writes ``optimizer_benchmark.csv`` and ``optimizer_benchmark.md``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dctctrl import ocp, params, report

#: The solve-time target of one optimum of the front [s].
TARGET_S = 60.0


def run(out: Path, quick: bool = False) -> dict:
    p = params.reference()
    five = ocp.constant_run(p, 5e6).engagement_time_s
    tc = ocp.HybridShooting(knots=6) if quick else ocp.HybridShooting()
    prob = ocp.EngagementOCP(p, five, tc)
    P0 = np.full(prob.n, 5e6 / ocp.P_SCALE)
    prob.shoot(P0 * 1.01, derivatives=True)  # builds the sensitivity functions once
    t0 = time.perf_counter()
    prob.shoot(P0, derivatives=False)
    t_value = time.perf_counter() - t0
    t0 = time.perf_counter()
    prob.shoot(P0, derivatives=True)  # the sensitivities of the run just kept
    t_grad = time.perf_counter() - t0
    pressures = [5e6] if quick else ocp.BASELINE_PRESSURES
    constants = {ocp.constant_run(p, pa).engagement_time_s: pa for pa in pressures}  # as dctctrl optimize
    points = ocp.front(p, sorted(constants), tc, max_iter=2 if quick else 40, constants=constants)
    keys = ["bound_ms", "solve_s", "iterations", "solver_status", "engagement_time_ms", "clonk_max_rad_s", "verified"]
    rows = [[f"{pt.max_time_s * 1e3:.2f}", f"{pt.solution.solve_time_s:.1f}", pt.solution.iterations,
             pt.solution.status, f"{pt.verification.engagement_time_s * 1e3:.2f}",
             f"{pt.verification.clonk_max_rad_s:.4f}", pt.verification.verified] for pt in points]
    median = float(np.median([pt.solution.solve_time_s for pt in points]))
    methods = {}
    for method in ("trust-region", "ipopt"):
        prob = ocp.EngagementOCP(p, five, tc)
        sol = prob.solve(ocp.Objective("clonk", max_time_s=five), np.full(prob.n, 5e6 / ocp.P_SCALE),
                         max_iter=2 if quick else (40 if method == "trust-region" else 60), method=method)
        methods[method] = {"solve_s": sol.solve_time_s, "iterations": sol.iterations,
                           "engagement_time_ms": 1e3 * sol.engagement_time_s, "clonk_max_rad_s": sol.clonk_max_rad_s}
    speed = methods["ipopt"]["solve_s"] / methods["trust-region"]["solve_s"]
    summary = {"knots": tc.knots, "shoot_value_s": t_value, "shoot_gradient_extra_s": t_grad,
               "median_solve_s": median, "median_over_target": median / TARGET_S,
               "solves": [{k: v for k, v in zip(keys, r)} for r in rows], "methods": methods,
               "ipopt_over_trust_region_time": speed}
    report.write_csv(out / "optimizer_benchmark.csv", keys, rows)
    mrows = [[m, f"{v['solve_s']:.1f}", v["iterations"], f"{v['engagement_time_ms']:.2f}", f"{v['clonk_max_rad_s']:.4f}"]
             for m, v in methods.items()]
    (out / "optimizer_benchmark.md").write_text(
        f"# Optimiser benchmark ({tc.knots} knots)\n\n"
        f"One shooting to lock-up: {t_value:.2f} s; its exact gradient adds {t_grad:.2f} s.\n\n"
        + report.markdown_table(keys, rows)
        + f"\nMedian solve {median:.1f} s: {median / TARGET_S:.2f} x the {TARGET_S:g} s target.\n\n"
        "## The NLP methods from the constant of 5 MPa's time (one start each)\n\n"
        + report.markdown_table(["method", "solve [s]", "iterations", "time [ms]", "clonk [rad/s]"], mrows)
        + f"\nIPOPT takes {speed:.2f} x the trust region's time.\n")
    return summary
