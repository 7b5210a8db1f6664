"""The cost of a verification sample: one profile over the default 64 members on the damped backlash model.

Run: ``dctctrl run spread_cost [--quick]``: ``dctctrl spread 5MPa --model-variant
backlash-damped --baseline none --compiled`` (constant 5 MPa, 64 members of seed 1)
on local worker processes, timed in this one run. Reported: wall time of the runs, CPU
time summed over the workers (simulator builds included), CPU per run, and the
real-time factor (simulated seconds per CPU second). Machines are shared and noisy:
compare numbers from one run only; ``docs/benchmarks.md`` keeps them with the machine
and date.

Quick mode: 2 members, no compiled code.
"""

from __future__ import annotations

import time
from pathlib import Path

from dctctrl import params, spread
from dctctrl import studies as E

PROFILE = "5MPa"
EVALUATION = "backlash-damped"


def run(out: Path, quick: bool = False, workers: int = 2) -> dict:
    """Time the sample's runs into ``out``; returns the measured figures."""
    p = params.reference()
    n = 2 if quick else spread.DEFAULT_N
    dist = spread.load(spread.DEFAULT_SPREAD, p)
    plan = spread.make_plan(p, spread.parse_profiles([PROFILE], p), dist, n=n, evaluations=(EVALUATION,),
                            baseline="none", compiled=not quick)
    E.log(f"spread_cost: {PROFILE} x {n} members on {EVALUATION}, {workers} workers")
    t0 = time.perf_counter()
    s = spread.run(plan, Path(out) / "spread", workers=workers, progress=False)
    wall = time.perf_counter() - t0
    runs = s["counts"]["computed"]
    st = s["statistics"][0]
    simulated = st["engagement_time_s"]["mean"] * runs + 0.11 * runs  # the post-lockup window of every run
    out_s = {"profile": PROFILE, "evaluation": EVALUATION, "members": n, "runs": runs, "workers": workers,
             "compiled": not quick, "wall_s": wall, "runs_wall_s": s["wall_s"], "cpu_s": s["cpu_s"],
             "cpu_per_run_s": s["cpu_s"] / runs if runs else None,
             "real_time_factor_per_cpu": simulated / s["cpu_s"] if s["cpu_s"] else None,
             "clonk_mean_rad_s": st["clonk_max_rad_s"]["mean"], "clonk_p90_rad_s": st["clonk_max_rad_s"]["p90"]}
    (Path(out) / "spread_cost.md").write_text(
        f"# Cost of a verification sample\n\n{PROFILE} over {n} members on {EVALUATION}, {workers} workers"
        f"{', compiled' if not quick else ''}: {runs} runs in {s['wall_s']:.1f} s wall ({wall:.1f} s with the "
        f"pool's start), {s['cpu_s']:.1f} s CPU, {out_s['cpu_per_run_s']:.2f} s CPU per run.\n")
    return out_s
