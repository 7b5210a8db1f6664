"""What the event-scheduled family could reach if it knew each gearbox: one design per member.

Run: ``dctctrl run member_oracle [--quick]``. For each of 16 members of the distribution's
sample (numbers 64..79 of seed 1, the robust front's design pool, disjoint from the
verification sample), the event-scheduled command (:class:`dctctrl.ocp.families.EventFamily`)
is searched on that one member alone, on the backlash model with damped contacts: the
search of the robust front (:func:`dctctrl.ocp.robust.front` at one bound, CMA-ES from the
constant) with three times its generations (``GENERATIONS``: the optima's mean clonk over the
constant's is 0.625 at 12 generations and 0.488 at 36, so the search's reach sets it), the
engagement time held within constant 5 MPa's on that member.

Why. A command designed for the spread must serve every member at once; a command designed
for one member only has to serve that member. So the members' own optima, put together, are
what a single command of the family could at best reach over these members (up to the reach
of the search), and their mean clonk over the constant's mean is a bound on the robust
design's mean ratio at 5 MPa's bound. If that ratio is above 0.5, no command of the family
halves the constant's mean clonk.

Two checks of what the optima are:

* **Numerical noise.** A search meets each member's numerical noise (a member's clonk moves
  by a few per cent when the integration restarts at other instants), and could fit it.
  Each member's constant and optimum are run again at rtol ``CHECK_RTOL`` (atol
  ``CHECK_ATOL``): an optimum that only fits the noise does not keep its clonk there.
* **Transfer.** Each member's optimum runs on every other member of the study. Its mean
  clonk there over the constant's on the same members says whether what the search found
  is a property of the family (it transfers) or of the member (it does not).

Written: ``member_oracle.csv`` (one row per member: constant's and optimum's clonk
[rad/s] and engagement time [s], both again at the check's tolerance, the optimum's
transfer to the other members, its parameters), ``member_oracle_transfer.csv`` (every
optimum on every member) and ``member_oracle.md``.

Quick mode: 2 members, one generation of 2 commands each, the check at rtol 1e-9, no compiled code.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dctctrl import params, profiles, report, spread, sweep
from dctctrl import studies as E
from dctctrl.ocp import families, robust

PRESSURE_PA = 5e6
FIRST, MEMBERS = 64, 16
#: CMA-ES generations per member (the robust front's 12, three times over).
GENERATIONS = 36
#: Tolerances of the noise check (the design's are the spread study's, rtol 1e-8, atol 1e-10).
CHECK_RTOL, CHECK_ATOL = 1e-10, 1e-12
TABLE, TRANSFER = "member_oracle.csv", "member_oracle_transfer.csv"


def _member_design(p, dist, fam, member: int, engine, compiled: bool, generations: int,
                   popsize: int | None) -> dict:
    scen = robust.Scenarios(p, dist, "backlash-damped", 1, member, spread.DEFAULT_SEED, compiled)
    (point,) = robust.front(lambda _bound: fam, robust.ScenarioRunner(scen, engine), [PRESSURE_PA],
                            time_quantile=1.0, generations=generations, popsize=popsize)
    c, d = point.constant, point.design
    b = d.best
    return {"member": member, "constant_clonk_rad_s": float(c.clonk[0]), "constant_time_s": float(c.time_s[0]),
            "optimum_clonk_rad_s": float(b.clonk[0]), "optimum_time_s": float(b.time_s[0]),
            "ratio": float(b.clonk[0] / c.clonk[0]), "feasible": d.feasible, "runs": d.runs, "wall_s": d.wall_s,
            **{f"theta_{k}": v for k, v in fam.as_dict(b.theta).items()}}


def _theta(fam, row: dict) -> np.ndarray:
    return np.array([row[f"theta_{n}"] for n in fam.names])


def _check(p, dist, fam, rows: list[dict], engine, compiled: bool, rtol: float, atol: float) -> None:
    """Each member's constant and optimum again at ``rtol``/``atol``, into its row."""
    for r in rows:
        scen = robust.Scenarios(p, dist, "backlash-damped", 1, r["member"], spread.DEFAULT_SEED, compiled,
                                rtol=rtol, atol=atol)
        (c, _), (o, _) = robust.ScenarioRunner(scen, engine)([profiles.constant(PRESSURE_PA),
                                                              fam.profile(_theta(fam, r))])
        r.update({"constant_clonk_check_rad_s": float(c[0]), "optimum_clonk_check_rad_s": float(o[0]),
                  "ratio_check": float(o[0] / c[0])})


def _transfer(p, dist, fam, rows: list[dict], engine, compiled: bool) -> list[dict]:
    """Every member's optimum on every member (at least two); each row gets its mean over the others
    (``transfer_*``)."""
    scen = robust.Scenarios(p, dist, "backlash-damped", len(rows), rows[0]["member"], spread.DEFAULT_SEED, compiled)
    figures = robust.ScenarioRunner(scen, engine)([fam.profile(_theta(fam, r)) for r in rows])
    const_c = np.array([r["constant_clonk_rad_s"] for r in rows])
    const_t = np.array([r["constant_time_s"] for r in rows])
    matrix = []
    for i, (r, (c, t)) in enumerate(zip(rows, figures)):
        others = np.arange(len(rows)) != i
        within = t[others] <= const_t[others] * (1 + robust.TIME_RTOL)
        r.update({"transfer_clonk_mean_rad_s": float(np.mean(c[others])),
                  "transfer_ratio": float(np.mean(c[others]) / np.mean(const_c[others])),
                  "transfer_within_time": float(np.mean(within)), "own_rerun_clonk_rad_s": float(c[i])})
        matrix += [{"design_member": r["member"], "run_member": s["member"], "clonk_rad_s": float(c[j]),
                    "engagement_time_s": float(t[j]), "constant_clonk_rad_s": float(const_c[j]),
                    "constant_time_s": float(const_t[j])} for j, s in enumerate(rows)]
    return matrix


def run(out: Path, quick: bool = False, workers: int = 2) -> dict:
    """One design per member into ``out``, then the noise check and the transfer; returns the summary."""
    out = Path(out)
    p = params.reference()
    dist = spread.load(spread.DEFAULT_SPREAD, p)
    fam = families.EventFamily.of(p)
    members = range(FIRST, FIRST + (2 if quick else MEMBERS))
    rtol, atol = (1e-9, 1e-11) if quick else (CHECK_RTOL, CHECK_ATOL)
    E.log(f"member_oracle: {len(members)} members, each within its constant {PRESSURE_PA / 1e6:g} MPa's time")
    rows = []
    with sweep.make_engine(workers) as engine:
        for m in members:
            t0 = time.perf_counter()
            rows.append(_member_design(p, dist, fam, m, engine, not quick, 1 if quick else GENERATIONS,
                                       2 if quick else None))
            E.log(f"member_oracle: member {m}: {rows[-1]['ratio']:.3f} of the constant's clonk, "
                  f"{time.perf_counter() - t0:.0f} s")
        E.log(f"member_oracle: the constants and optima again at rtol {rtol:g}")
        _check(p, dist, fam, rows, engine, not quick, rtol, atol)
        E.log(f"member_oracle: each optimum on all {len(rows)} members")
        matrix = _transfer(p, dist, fam, rows, engine, not quick)
    report.write_csv(out / TABLE, list(rows[0]), [list(r.values()) for r in rows])
    report.write_csv(out / TRANSFER, list(matrix[0]), [list(r.values()) for r in matrix])

    def col(name):
        return np.array([r[name] for r in rows])

    const, best = col("constant_clonk_rad_s"), col("optimum_clonk_rad_s")
    transfer = col("transfer_ratio")
    s = {"members": len(rows), "pressure_pa": PRESSURE_PA, "constant_clonk_mean_rad_s": float(const.mean()),
         "optimum_clonk_mean_rad_s": float(best.mean()), "mean_ratio": float(best.mean() / const.mean()),
         "median_member_ratio": float(np.median(best / const)), "worst_member_ratio": float(np.max(best / const)),
         "best_member_ratio": float(np.min(best / const)),
         "check_rtol": rtol, "check_mean_ratio": float(col("optimum_clonk_check_rad_s").mean()
                                                       / col("constant_clonk_check_rad_s").mean()),
         "own_rerun_max_rel_diff": float(np.max(np.abs(col("own_rerun_clonk_rad_s") / best - 1.0))),
         "transfer_mean_ratio": float(np.mean(transfer)), "transfer_best_ratio": float(np.min(transfer)),
         "transfer_worst_ratio": float(np.max(transfer)),
         "transfer_quieter_share": float(np.mean([m["clonk_rad_s"] < m["constant_clonk_rad_s"] for m in matrix
                                                  if m["design_member"] != m["run_member"]]))}
    (out / "member_oracle.md").write_text(
        f"# Per-member optima of the event-scheduled family\n\nDamped backlash model, members "
        f"{FIRST}..{FIRST + len(rows) - 1} of seed {spread.DEFAULT_SEED}, each design on its own member within "
        f"constant {PRESSURE_PA / 1e6:g} MPa's engagement time there.\n\n"
        + report.markdown_table(["figure", "value"], [
            ["members", s["members"]], ["constant's mean clonk [rad/s]", f"{s['constant_clonk_mean_rad_s']:.4f}"],
            ["per-member optima's mean clonk [rad/s]", f"{s['optimum_clonk_mean_rad_s']:.4f}"],
            ["ratio of the means", f"{s['mean_ratio']:.3f}"],
            ["member ratio: best / median / worst",
             f"{s['best_member_ratio']:.3f} / {s['median_member_ratio']:.3f} / {s['worst_member_ratio']:.3f}"],
            [f"ratio of the means at rtol {rtol:g}", f"{s['check_mean_ratio']:.3f}"],
            ["an optimum on the other members over the constant there: mean / best / worst",
             f"{s['transfer_mean_ratio']:.3f} / {s['transfer_best_ratio']:.3f} / {s['transfer_worst_ratio']:.3f}"],
            ["an optimum quieter than the constant on another member", f"{100 * s['transfer_quieter_share']:.0f}%"]]))
    return s
