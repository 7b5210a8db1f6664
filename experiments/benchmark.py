"""Simulation benchmark: ``dctctrl run benchmark [--quick]``, same as ``dctctrl bench``.

Our simulator against the paper's method (RK45, max step 1e-6 s, 1e-7 s with
backlash, rtol 1e-4, atol 1e-7) and against the best-tuned implicit scipy
method with the exact Jacobian, on the same right-hand side, with accuracy
against a tight-tolerance reference; real-time factor; our simulator also on
compiled stage functions; integrator steps and cost per step, and the limit
they set; cost growth with propshaft refinement (4, 8, 16, 32 elements).
"""

from __future__ import annotations

import json
from pathlib import Path

from dctctrl import bench, params, report


def run(out: Path, quick: bool = False) -> dict:
    res = bench.run(params.reference(), quick=quick, progress=lambda msg: None)
    keys = ["case", "method", "wall_s", "engagement_time_rel", "clonk_rel", "final_state_rel", "nx", "build_s",
            "cvodes_steps", "post_lockup_steps", "us_per_step", "rhs_us_per_step", "jac_us_per_step", "rhs_evals",
            "jac_evals", "linear_solves", "integrator_calls", "cpu_s", "pre_lockup_wall_s", "pre_lockup_cpu_s",
            "engaged_wall_s", "engaged_cpu_s", "engaged_speedup", "realtime_factor", "events", "modes"]
    rows = [[r.get(k, "") for k in keys] for r in res["rows"]]
    report.write_csv(out / "bench.csv", keys, rows)
    (out / "benchmark.md").write_text("# Simulation benchmark\n\n" + report.markdown_table(keys, rows)
                                      + f"\n```json\n{json.dumps(res['summary'], indent=2)}\n```\n")
    return res["summary"]
