"""The cost of one robust solve: the event-scheduled design at constant 5 MPa's engagement-time bound.

Run: ``dctctrl run robust_solve [--quick]``: ``dctctrl optimize --design backlash-damped --at 5MPa
--compiled`` with the default design (12 scenarios, 12 CMA-ES generations; :mod:`dctctrl.ocp.robust`)
and its verification on the default 64-member sample, timed in this one run. Reported: the
solve's wall time, the share of it spent running engagements (the rest is the search and the
process pool), the engagements run, and the verification's wall time. Machines are shared and
noisy: compare numbers from one run only; ``docs/benchmarks.md`` keeps them with the machine and
date.

Quick mode: 2 scenarios, one generation of 2 commands, 2 verification members on the damped
model, no compiled code.
"""

from __future__ import annotations

import time
from pathlib import Path

from dctctrl import api
from dctctrl import studies as E


def run(out: Path, quick: bool = False, workers: int = 2) -> dict:
    """Time the solve into ``out / "robust"``; returns the measured figures."""
    settings = ({"scenarios": 2, "generations": 1, "popsize": 2, "verify_n": 2,
                 "verify_evaluations": ("backlash-damped",)} if quick else {})
    E.log(f"robust_solve: event-scheduled design at constant 5 MPa's bound, {workers} workers")
    t0 = time.perf_counter()
    front = api.robust_optimize("reference", at=[5e6], workers=workers, compiled=not quick, out=Path(out) / "robust",
                                progress=False, **settings)
    wall = time.perf_counter() - t0
    (point,) = front.data["front"]
    d = point["design"]
    v = point["verification"]["backlash-damped"]
    s = {"design_wall_s": d["wall_s"], "simulation_wall_s": d["simulation_wall_s"],
         "simulation_share": d["simulation_wall_s"] / d["wall_s"], "evaluations": d["evaluations"],
         "runs": d["runs"], "total_wall_s": wall, "verification_wall_s": wall - d["wall_s"],
         "workers": workers, "compiled": not quick, "scenarios": front.data["scenarios"]["n"],
         "generations": front.data["generations"], "clonk_mean_rad_s": v["clonk_mean_rad_s"],
         "mean_ratio": v["mean_ratio"], "time_p90_s": v["time_p90_s"], "constant_time_p90_s": v["constant_time_p90_s"]}
    (Path(out) / "robust_solve.md").write_text(
        f"# One robust solve\n\nEvent-scheduled design at constant 5 MPa's bound, {s['scenarios']} scenarios, "
        f"{s['generations']} generations, {workers} workers{', compiled' if not quick else ''}: "
        f"{d['wall_s']:.1f} s ({100 * s['simulation_share']:.0f}% running {d['runs']} engagements), then "
        f"{s['verification_wall_s']:.1f} s of verification. Verification sample: mean clonk "
        f"{v['clonk_mean_rad_s']:.4f} rad/s, {v['mean_ratio']:.2f} of the constant's.\n")
    return s
