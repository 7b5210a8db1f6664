"""Our simulator, as a user runs it, against the paper's method over whole engagements at equal accuracy.

Run: ``dctctrl run paper_speedup [--quick]``. Without backlash, at 2 and 10 MPa:

* the paper's method (``bench.PAPER``: RK45, max step 1e-6 s, rtol 1e-4, atol 1e-7) over
  the whole engagement, every stage included;
* ours with the default options on compiled stage functions (the exact engaged stage, and
  the SUNDIALS loop where the system has it), at the loosest tolerance of ``bench.LADDER``
  that is as accurate in engagement time, clonk and final state (``bench.equal_accuracy``);

both measured against CasADi's CVODES at rtol 1e-12 through every stage. The speed-up is
the paper's wall time over ours, from one run; ``dctctrl bench`` makes the same comparison
with CVODES through every stage for ours. Machines are shared and noisy: compare numbers
from one run only; ``docs/benchmarks.md`` keeps them with the machine and date.

Quick mode: 10 MPa only, interpreted, a fast stand-in for the paper's method
(LSODA, rtol 1e-6) and a reference at rtol 1e-10, so that it checks the procedure in a
few seconds; its speed-up means nothing.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from dctctrl import bench, params, report
from dctctrl import studies as E
from dctctrl.integrators import Scipy, stage_loop
from dctctrl.simulate import Options

VARIANT = "no-backlash"


def run(out: Path, quick: bool = False) -> dict:
    """Time both methods at each pressure into ``out``; returns the measured figures."""
    p = params.reference()
    pressures = [10e6] if quick else [2e6, 10e6]
    paper = Scipy("LSODA", rtol=1e-6, atol=1e-8) if quick else bench.PAPER[VARIANT]
    ref_rtol = 1e-10 if quick else bench.REFERENCE_RTOL[VARIANT]
    ours = Options(compiled=not quick)
    figures = {"paper_method": repr(paper), "ours": {"compiled": ours.compiled, "engaged": ours.engaged,
                                                     "stage_loop": stage_loop(ours.compiled)}, "cases": {}}
    rows = []
    for pressure in pressures:
        key = f"{VARIANT}@{pressure / 1e6:g}MPa"
        E.log(f"paper_speedup: {key}: reference, the paper's method, then ours down the ladder")
        ref, _ = bench._timed(p, pressure, VARIANT, Options(rtol=ref_rtol, atol=ref_rtol * 1e-2, engaged="cvodes"))
        t0 = time.perf_counter()
        # every stage through the paper's method, the engaged one included
        paper_res, paper_wall = bench._timed(p, pressure, VARIANT, Options(integrator=paper, engaged="cvodes"))
        paper_acc = bench._accuracy(paper_res, ref)
        eq, tried = bench.equal_accuracy(p, pressure, VARIANT, ours, paper_acc, ref)
        case = {"paper_wall_s": paper_wall, "paper_accuracy": paper_acc, "simulated_s": float(paper_res.t[-1]),
                "tried": tried, "equal": eq, "speedup": paper_wall / eq["wall_s"] if eq else None,
                "case_wall_s": time.perf_counter() - t0}
        figures["cases"][key] = case
        rows.append([key, "paper's method (full run)", f"{paper_wall:.3g}", *_acc(paper_acc)])
        rows += [[key, f"ours, rtol {e['rtol']:g}" + (" (as accurate)" if e is eq else ""), f"{e['wall_s']:.3g}",
                  *_acc(e["accuracy"])] for e in tried]
        E.log(f"paper_speedup: {key}: paper {paper_wall:.1f} s; ours as accurate "
              + (f"at rtol {eq['rtol']:g}: {eq['wall_s']:.3f} s, {case['speedup']:.0f}x" if eq else "at no level"))
    keys = ["case", "method", "wall_s", "engagement_time_rel", "clonk_rel", "final_state_rel"]
    report.write_csv(out / "paper_speedup.csv", keys, rows)
    (out / "paper_speedup.md").write_text(
        "# Our simulator against the paper's method, whole engagements at equal accuracy\n\n"
        + report.markdown_table(keys, rows) + f"\n```json\n{json.dumps(figures, indent=2, default=str)}\n```\n")
    return figures


def _acc(a: dict) -> list[str]:
    return [f"{a[k]:.3g}" for k in ("engagement_time_rel", "clonk_rel", "final_state_rel")]
