"""What the event-scheduled family could reach if it knew each gearbox: one design per member.

Run: ``dctctrl run member_oracle [--quick]``. For each of 16 members of the distribution's
sample (numbers 64..79 of seed 1, the robust front's design pool, disjoint from the
verification sample), the event-scheduled command (:class:`dctctrl.ocp.families.EventFamily`)
is searched on that one member alone, on the backlash model with damped contacts: the
same search as the robust front (:func:`dctctrl.ocp.robust.front` at one bound, CMA-ES, 12
generations from the constant), with the engagement time held within constant 5 MPa's on that member.

Why. A command designed for the spread must serve every member at once; a command designed
for one member only has to serve that member. So the members' own optima, put together, are
what a single command of the family could at best reach over these members (up to the reach
of the search, which is the same in both), and their mean clonk over the constant's mean
is a bound on the robust design's mean ratio at 5 MPa's bound. It is optimistic, too: each
member's design also fits that member's numerical noise. If that ratio is above 0.5, no
command of the family halves the constant's mean clonk.

Written: ``member_oracle.csv`` (one row per member: constant's and optimum's clonk
[rad/s] and engagement time [s], the optimum's parameters), ``member_oracle.md``.

Quick mode: 1 member, one generation of 2 commands, no compiled code.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dctctrl import params, report, spread, sweep
from dctctrl import studies as E
from dctctrl.ocp import families, robust

PRESSURE_PA = 5e6
FIRST, MEMBERS = 64, 16
TABLE = "member_oracle.csv"


def _member_design(p, dist, member: int, engine, compiled: bool, generations: int, popsize: int | None) -> dict:
    scen = robust.Scenarios(p, dist, "backlash-damped", 1, member, spread.DEFAULT_SEED, compiled)
    fam = families.EventFamily.of(p)
    (point,) = robust.front(lambda _bound: fam, robust.ScenarioRunner(scen, engine), [PRESSURE_PA],
                            time_quantile=1.0, generations=generations, popsize=popsize)
    c, d = point.constant, point.design
    b = d.best
    return {"member": member, "constant_clonk_rad_s": float(c.clonk[0]), "constant_time_s": float(c.time_s[0]),
            "optimum_clonk_rad_s": float(b.clonk[0]), "optimum_time_s": float(b.time_s[0]),
            "ratio": float(b.clonk[0] / c.clonk[0]), "feasible": d.feasible, "runs": d.runs, "wall_s": d.wall_s,
            **{f"theta_{k}": v for k, v in fam.as_dict(b.theta).items()}}


def run(out: Path, quick: bool = False, workers: int = 2) -> dict:
    """One design per member into ``out``; returns the summary."""
    out = Path(out)
    p = params.reference()
    dist = spread.load(spread.DEFAULT_SPREAD, p)
    members = range(FIRST, FIRST + (1 if quick else MEMBERS))
    E.log(f"member_oracle: {len(members)} members, each within its constant {PRESSURE_PA / 1e6:g} MPa's time")
    engine = sweep.make_engine(workers)
    rows = []
    try:
        for m in members:
            t0 = time.perf_counter()
            rows.append(_member_design(p, dist, m, engine, not quick, 1 if quick else 12, 2 if quick else None))
            E.log(f"member_oracle: member {m}: {rows[-1]['ratio']:.3f} of the constant's clonk, "
                  f"{time.perf_counter() - t0:.0f} s")
    finally:
        engine.close()
    report.write_csv(out / TABLE, list(rows[0]), [list(r.values()) for r in rows])
    const = np.array([r["constant_clonk_rad_s"] for r in rows])
    best = np.array([r["optimum_clonk_rad_s"] for r in rows])
    s = {"members": len(rows), "pressure_pa": PRESSURE_PA, "constant_clonk_mean_rad_s": float(const.mean()),
         "optimum_clonk_mean_rad_s": float(best.mean()), "mean_ratio": float(best.mean() / const.mean()),
         "median_member_ratio": float(np.median(best / const)), "worst_member_ratio": float(np.max(best / const)),
         "best_member_ratio": float(np.min(best / const))}
    (out / "member_oracle.md").write_text(
        f"# Per-member optima of the event-scheduled family\n\nDamped backlash model, members "
        f"{FIRST}..{FIRST + len(rows) - 1} of seed {spread.DEFAULT_SEED}, each design on its own member within "
        f"constant {PRESSURE_PA / 1e6:g} MPa's engagement time there.\n\n"
        + report.markdown_table(["figure", "value"], [
            ["members", s["members"]], ["constant's mean clonk [rad/s]", f"{s['constant_clonk_mean_rad_s']:.4f}"],
            ["per-member optima's mean clonk [rad/s]", f"{s['optimum_clonk_mean_rad_s']:.4f}"],
            ["ratio of the means", f"{s['mean_ratio']:.3f}"],
            ["member ratio: best / median / worst",
             f"{s['best_member_ratio']:.3f} / {s['median_member_ratio']:.3f} / {s['worst_member_ratio']:.3f}"]]))
    return s
