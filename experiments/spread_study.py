"""The shipped profiles over the production spread: every constant, open-loop, event-scheduled and optimal profile.

Run: ``dctctrl run spread_study [--quick]``. Two studies on the default verification
sample of ``models/spread.toml`` (:mod:`dctctrl.spread`), each against the constant of
equal nominal engagement time:

* **damped** -- constant 1, 2, 3, 4, 5 and 10 MPa, the profiles of ``controllers/``
  (step, ramp, two-level, table, piecewise-constant, piecewise-linear, event-scheduled)
  and every point of the shipped optimal front, over 64 members, without backlash and on
  the damped-contact backlash model;
* **calibrated** -- the same profiles on the backlash model with the paper-calibrated
  contacts over the first 16 members: the rattle is chaotic, so its figures are sample
  means with their standard errors, on a smaller sample for the cost.

Each study is the ``dctctrl spread`` run of the same arguments, written to ``damped/``
and ``calibrated/`` (``spread.csv``, ``members.csv``, ``spread.png``, ``report.md``,
``summary.json``); ``spread_study.md`` holds both tables and the cost of each study.
For a run that can be interrupted and resumed, give ``dctctrl spread`` the same
arguments (the experiment's folder is written whole at the end, as every experiment's).

Quick mode: constant 5 MPa and the event-scheduled profile, 2 members, no backlash.
"""

from __future__ import annotations

from pathlib import Path

from dctctrl import params, report, spread
from dctctrl import studies as E

CONSTANTS = ("1MPa", "2MPa", "3MPa", "4MPa", "5MPa", "10MPa")
SHIPPED = ("step", "ramp", "two_level", "table", "piecewise_constant", "piecewise_linear", "event_scheduled")
#: (folder, evaluations, members) of each study.
STUDIES = (("damped", ("no-backlash", "backlash-damped"), spread.DEFAULT_N), ("calibrated", ("backlash",), 16))
QUICK = (("damped", ("no-backlash",), 2),)


def _front(p: params.PowertrainParams) -> list:
    from dctctrl import optimize, profiles
    from dctctrl.resources import package_dir

    points = optimize.current_front(package_dir("dctctrl.controllers") / "optimal" / p.name / "front.json", p) or []
    return [(f"optimal_{pt['profile'].stem}", profiles.load_profile(pt["profile"])) for pt in points]


def run(out: Path, quick: bool = False) -> dict:
    """Run the studies into ``out``; returns the JSON-able summary (each study's :func:`dctctrl.spread.summary`)."""
    p = params.reference()
    names = ("5MPa", "event_scheduled") if quick else CONSTANTS + SHIPPED
    named = spread.parse_profiles(list(names), p) + ([] if quick else _front(p))
    dist = spread.load(spread.DEFAULT_SPREAD, p)
    results, parts = {}, [f"# Profiles over the production spread ({p.name})" + (" (quick)" if quick else "") + "\n"]
    for folder, evaluations, n in QUICK if quick else STUDIES:
        E.log(f"spread_study: {folder}: {len(named)} profiles x {n} members on {', '.join(evaluations)}")
        plan = spread.make_plan(p, named, dist, n=n, evaluations=evaluations, compiled=not quick, log=E.log)
        s = spread.run(plan, Path(out) / folder, progress=False)
        results[folder] = s
        parts.append(f"## {folder}: {n} members of seed {plan.seed}, {s['wall_s']:.0f} s wall, {s['cpu_s']:.0f} s "
                     f"CPU for {s['counts']['computed']} runs ([report]({folder}/report.md))\n")
        for ev in evaluations:
            parts.append(f"### {ev}\n\n" + report.markdown_table(spread.TABLE_HEADER,
                                                                 spread.table_rows(s["statistics"], ev)))
    (Path(out) / "spread_study.md").write_text("\n".join(parts))
    return {"model": p.name, "quick": quick, "studies": results}
