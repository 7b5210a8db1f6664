"""Whether a command learnt on one gearbox keeps its advantage from one shift to the next.

Run: ``dctctrl run shift_to_shift [--quick]``. ``member_oracle`` found that the event-scheduled
command (:class:`dctctrl.ocp.families.EventFamily`) searched on one member alone halves that
member's clonk, but not the other members': what the search finds belongs to the gearbox. A
transmission controller could learn it on its own gearbox. This study asks whether the gain
survives what changes between two shifts of the same gearbox.

What changes from shift to shift (``SHIFT_VARIATION``, the entries of ``models/spread.toml``
that a gearbox does not fix; everything else -- lash, contact damping, regulator -- stays the
member's):

* **chamfer alignment** and **dog tooth landing**, drawn anew over their whole range: where the
  sleeve's teeth meet the gear's is set by the random angle between them at contact;
* **command timing**, anew over 0..1 ms: the phase of the controller's 1 ms task against the
  physical start;
* **oil temperature**, within +-5 degC of the member's: a controller that reads the sump
  temperature can keep one command per 10 degC band;
* **cone friction**, within +-0.03 of the member's factor: the lining's temperature and
  sliding history between shifts.

For each of ``MEMBERS`` members (numbers 64.. of seed 1, the robust designs' pool), on the
backlash model with damped contacts, at constant 5 MPa's engagement time:

1. **The member's own optimum**, searched on the member alone as ``member_oracle`` does
   (``GENERATIONS`` generations of CMA-ES from the constant).
2. **That optimum on the member's shifts**: ``CHECK_SHIFTS`` shifts drawn for the member
   (their own random streams, seed ``SHIFT_SEED + member``), against the constant on the
   same shifts.
3. **A command adapted to the member's shifts**: the family searched on ``DESIGN_SHIFTS``
   other shifts of the member for the least mean clonk (the adaptation's objective), its
   engagement time's 90% quantile held within the constant's there, started from the
   better of the constant and step 1's optimum; then run on step 2's shifts, which its
   search never saw.
4. **Which variable takes the optimum's gain away**: the constant and step 1's optimum on
   ``CHECK_SHIFTS / 2`` shifts of the member that vary one entry of ``SHIFT_VARIATION`` alone.
5. **The task locked to the command**: step 2's shifts again, with the same draws but the
   timing within +- ``LOCKED_TIMING_S`` of the member's, for all three commands: whether a
   controller that starts its 1 ms task with the shift would keep the gain.

The ratio of step 3's mean clonk to the constant's on the checked shifts is what learning a
command on each gearbox could reach at best (up to the search's reach), if the controller
cannot sense the shift-to-shift variables.

Written: ``shift_to_shift.csv`` (one row per member; while the study runs, its temporary
folder holds the members finished so far), ``shift_to_shift_runs.csv`` (every checked
shift: the constant, the member's optimum and the adapted command, column ``varied`` naming
the check: ``all`` for step 2, an entry's name for step 4, ``all, task locked`` for step 5)
and ``shift_to_shift.md``.

Quick mode: 1 member, one generation of 2 commands per search, 2 shifts each, no compiled code.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dctctrl import params, profiles, report, spread, sweep
from dctctrl import studies as E
from dctctrl.experiments import member_oracle
from dctctrl.ocp import families, risk, robust

PRESSURE_PA = member_oracle.PRESSURE_PA
FIRST, MEMBERS = member_oracle.FIRST, 8
GENERATIONS = member_oracle.GENERATIONS
ADAPT_GENERATIONS = 12
DESIGN_SHIFTS, CHECK_SHIFTS = 6, 16
#: Shifts of member ``m`` are drawn with seed ``SHIFT_SEED + m``; the checked ones from ``CHECK_FIRST`` on.
SHIFT_SEED, CHECK_FIRST = 1000, 1000
TIME_QUANTILE = 0.9
#: Entry of ``models/spread.toml`` -> its variation from shift to shift (None: the whole range anew;
#: a number: +- that much about the gearbox's value, in the entry's unit).
SHIFT_VARIATION = {"chamfer alignment": None, "dog tooth landing": None, "command timing": None,
                   "oil temperature": 5.0, "cone friction": 0.03}
#: The task locked to the command instead (its phase against the physical start nearly fixed): the
#: timing within +- this of the member's [s], a fiftieth of the sample period.
LOCKED_TIMING_S = 2e-5
LOCKED = "all, task locked"
COMMANDS = ("constant", "own_optimum", "adapted")
TABLE, RUNS = "shift_to_shift.csv", "shift_to_shift_runs.csv"


def _shifts(p, shift_dist, member: int, n: int, first: int, compiled: bool) -> robust.Scenarios:
    return robust.Scenarios(p, shift_dist, "backlash-damped", n, first, SHIFT_SEED + member, compiled)


def _adapt(fam, runner: robust.ScenarioRunner, own_theta, generations: int, popsize) -> tuple[robust.Design, float]:
    """The family's command of least mean clonk on ``runner``'s shifts, within the constant's time quantile there;
    and the constant's mean clonk there [rad/s]."""
    ((c, t),) = runner([profiles.constant(PRESSURE_PA)])
    objective = robust.RobustObjective(risk.quantile(t, TIME_QUANTILE), TIME_QUANTILE, risk.RiskMeasure(weight=0.0))
    evaluate = robust.FamilyEvaluator(fam, runner)
    starts = [fam.constant(PRESSURE_PA), fam.clip(own_theta)]
    scored = [objective.score(robust.Evaluation(th, np.asarray(cc), np.asarray(tt)))
              for th, (cc, tt) in zip(starts, evaluate(starts))]
    start = starts[1] if robust._better(objective, scored[1], scored[0]) else starts[0]
    return robust.design(fam, objective, evaluate, start, generations=generations, popsize=popsize), float(np.mean(c))


def _member(p, dist, fam, m: spread.Member, engine, quick: bool) -> tuple[dict, list[dict]]:
    compiled, popsize = not quick, (2 if quick else None)
    own = member_oracle._member_design(p, dist, fam, m.index, engine, compiled, 1 if quick else GENERATIONS,
                                       popsize)
    own_theta = member_oracle._theta(fam, own)
    shift_dist = dist.given(m, SHIFT_VARIATION)
    n_design, n_check = (2, 2) if quick else (DESIGN_SHIFTS, CHECK_SHIFTS)
    design_runner = robust.ScenarioRunner(_shifts(p, shift_dist, m.index, n_design, 0, compiled), engine)
    adapted, design_constant = _adapt(fam, design_runner, own_theta, 1 if quick else ADAPT_GENERATIONS, popsize)
    check = robust.ScenarioRunner(_shifts(p, shift_dist, m.index, n_check, CHECK_FIRST, compiled), engine)
    commands = {"constant": profiles.constant(PRESSURE_PA), "own_optimum": fam.profile(own_theta),
                "adapted": fam.profile(adapted.best.theta)}
    figures = dict(zip(commands, check(list(commands.values()))))
    (cc, ct), (oc, ot), (ac, at) = figures["constant"], figures["own_optimum"], figures["adapted"]
    bound = risk.quantile(ct, TIME_QUANTILE)
    row = {"member": m.index, "member_constant_clonk_rad_s": own["constant_clonk_rad_s"],
           "member_optimum_clonk_rad_s": own["optimum_clonk_rad_s"], "member_ratio": own["ratio"],
           "shifts_constant_clonk_mean_rad_s": float(np.mean(cc)),
           "shifts_optimum_clonk_mean_rad_s": float(np.mean(oc)), "shifts_optimum_ratio": float(np.mean(oc) / np.mean(cc)),
           "shifts_optimum_quieter": float(np.mean(oc < cc)),
           "adapted_design_ratio": float(adapted.best.risk / design_constant),
           "shifts_adapted_clonk_mean_rad_s": float(np.mean(ac)), "shifts_adapted_ratio": float(np.mean(ac) / np.mean(cc)),
           "shifts_adapted_quieter": float(np.mean(ac < cc)),
           "shifts_constant_time_p90_s": bound, "shifts_adapted_time_p90_s": risk.quantile(at, TIME_QUANTILE),
           "shifts_optimum_time_p90_s": risk.quantile(ot, TIME_QUANTILE), "adapted_feasible": adapted.feasible,
           "runs": own["runs"] + 1 + design_runner.runs + check.runs, "failed_checks": int(np.sum(~np.isfinite(ac + oc + cc))),
           **{f"own_{k}": v for k, v in fam.as_dict(own_theta).items()},
           **{f"adapted_{k}": v for k, v in fam.as_dict(adapted.best.theta).items()}}
    runs = _rows(m, "all", check.scenarios, figures)
    # whether a task locked to the command keeps the gain: the same shifts with the timing held
    locked, locked_runs = _locked(p, dist, m, commands, engine, n_check, compiled)
    row.update(locked)
    row["runs"] += len(locked_runs) * len(commands)  # every command on every locked shift
    runs += locked_runs
    # which variable takes the member's optimum's gain away: its shifts with that one varied alone
    for name, width in SHIFT_VARIATION.items():
        alone = robust.ScenarioRunner(_shifts(p, dist.given(m, {name: width}), m.index, max(2, n_check // 2),
                                              CHECK_FIRST, compiled), engine)
        pair = {k: commands[k] for k in ("constant", "own_optimum")}
        figs = dict(zip(pair, alone(list(pair.values()))))
        row[f"only_{_slug(name)}_optimum_ratio"] = float(np.mean(figs["own_optimum"][0]) / np.mean(figs["constant"][0]))
        row["runs"] += alone.runs
        runs += _rows(m, name, alone.scenarios, figs)
    return row, runs


def _locked(p, dist, m: spread.Member, commands: dict, engine, n_check: int, compiled: bool) -> tuple[dict, list]:
    """``commands`` on the checked shifts of ``m`` with the task locked to the command: the same draws, but the
    timing within +- ``LOCKED_TIMING_S`` of the member's. Returns the ratios to the constant and the rows."""
    shifts = dist.given(m, {**SHIFT_VARIATION, "command timing": LOCKED_TIMING_S})
    runner = robust.ScenarioRunner(_shifts(p, shifts, m.index, n_check, CHECK_FIRST, compiled), engine)
    figures = dict(zip(commands, runner(list(commands.values()))))
    const = np.mean(figures["constant"][0])
    ratios = {f"locked_{k}_ratio": float(np.mean(figures[k][0]) / const) for k in commands if k != "constant"}
    return ratios, _rows(m, LOCKED, runner.scenarios, figures)


def _pooled(runs: list[dict], varied: str, names: dict) -> dict:
    """Over every shift of the check ``varied``, each command against the constant: the ratio of the means,
    the standard error of the paired difference [rad/s] and the share quieter, under the keys
    ``<names[command]>_mean_ratio``, ``_diff_se_rad_s`` and ``_quieter_share``."""
    sub = [r for r in runs if r["varied"] == varied]
    const = np.array([r["constant_clonk_rad_s"] for r in sub])
    out = {}
    for k, key in names.items():
        c = np.array([r[f"{k}_clonk_rad_s"] for r in sub])
        out.update({f"{key}_mean_ratio": float(np.mean(c) / np.mean(const)),
                    f"{key}_diff_se_rad_s": float(np.std(c - const, ddof=1) / np.sqrt(len(sub))),
                    f"{key}_quieter_share": float(np.mean(c < const))})
    return out


def _slug(name: str) -> str:
    return name.replace(" ", "_")


def _rows(m: spread.Member, varied: str, scenarios: robust.Scenarios, figures: dict) -> list[dict]:
    """One row per shift: the clonk [rad/s] and engagement time [s] of every command in ``figures`` (nan: not run)."""
    return [{"member": m.index, "varied": varied, "shift": s.index, "chamfer": s.chamfer,
             **{f"{name}_clonk_rad_s": float(figures[name][0][j]) if name in figures else float("nan")
                for name in COMMANDS},
             **{f"{name}_time_s": float(figures[name][1][j]) if name in figures else float("nan") for name in COMMANDS}}
            for j, s in enumerate(scenarios.members)]


def run(out: Path, quick: bool = False, workers: int = 2) -> dict:
    """Each member's optimum and its adapted command on the member's shifts, into ``out``; returns the summary."""
    out = Path(out)
    p = params.reference()
    dist = spread.load(spread.DEFAULT_SPREAD, p)
    fam = families.EventFamily.of(p)
    members = dist.sample(1 if quick else MEMBERS, spread.DEFAULT_SEED, FIRST)
    E.log(f"shift_to_shift: {len(members)} members, their optima and adapted commands on their own shifts")
    rows, runs = [], []
    with sweep.make_engine(workers) as engine:
        for m in members:
            t0 = time.perf_counter()
            row, shifts = _member(p, dist, fam, m, engine, quick)
            rows.append(row)
            runs += shifts
            report.write_csv(out / TABLE, list(rows[0]), [list(r.values()) for r in rows])
            report.write_csv(out / RUNS, list(runs[0]), [list(r.values()) for r in runs])
            E.log(f"shift_to_shift: member {m.index}: alone {row['member_ratio']:.3f}, its optimum on its shifts "
                  f"{row['shifts_optimum_ratio']:.3f}, adapted {row['shifts_adapted_ratio']:.3f} of the constant, "
                  f"{time.perf_counter() - t0:.0f} s")

    def col(name):
        return np.array([r[name] for r in rows])

    const = np.array([r["constant_clonk_rad_s"] for r in runs if r["varied"] == "all"])
    s = {"members": len(rows), "shifts_per_member": len(const) // len(rows), "pressure_pa": PRESSURE_PA,
         "member_mean_ratio": float(col("member_optimum_clonk_rad_s").mean() / col("member_constant_clonk_rad_s").mean()),
         "shifts_constant_clonk_mean_rad_s": float(const.mean()),
         **_pooled(runs, "all", {"own_optimum": "shifts_optimum", "adapted": "shifts_adapted"}),
         **_pooled(runs, LOCKED, {k: f"locked_{k}" for k in COMMANDS[1:]}),
         "adapted_within_time_share": float(np.mean(col("shifts_adapted_time_p90_s")
                                                    <= col("shifts_constant_time_p90_s") * (1 + robust.TIME_RTOL))),
         "runs": int(col("runs").sum()),
         **{f"only_{_slug(n)}_optimum_mean_ratio": float(np.mean(col(f"only_{_slug(n)}_optimum_ratio")))
            for n in SHIFT_VARIATION}}
    (out / "shift_to_shift.md").write_text(
        f"# Per-gearbox commands from shift to shift\n\nDamped backlash model, members {FIRST}..{FIRST + len(rows) - 1}"
        f" of seed {spread.DEFAULT_SEED}, {s['shifts_per_member']} checked shifts each, at constant "
        f"{PRESSURE_PA / 1e6:g} MPa's engagement time. Varied from shift to shift: "
        + ", ".join(f"{k} ({'anew' if v is None else f'+-{v:g}'})" for k, v in SHIFT_VARIATION.items()) + ".\n\n"
        + report.markdown_table(["figure", "value"], [
            ["the member's optimum on the member alone, over the constant (ratio of the means)",
             f"{s['member_mean_ratio']:.3f}"],
            ["the constant's mean clonk on the checked shifts [rad/s]", f"{s['shifts_constant_clonk_mean_rad_s']:.4f}"],
            ["the member's optimum on its shifts: ratio of the means / paired SE [rad/s] / quieter",
             f"{s['shifts_optimum_mean_ratio']:.3f} / {s['shifts_optimum_diff_se_rad_s']:.4f} / "
             f"{100 * s['shifts_optimum_quieter_share']:.0f}%"],
            ["the command adapted to its shifts: ratio of the means / paired SE [rad/s] / quieter",
             f"{s['shifts_adapted_mean_ratio']:.3f} / {s['shifts_adapted_diff_se_rad_s']:.4f} / "
             f"{100 * s['shifts_adapted_quieter_share']:.0f}%"],
            ["adapted commands within the constant's p90 time on the checked shifts",
             f"{100 * s['adapted_within_time_share']:.0f}%"],
            *[[f"task locked to the command (timing within +-{LOCKED_TIMING_S * 1e3:g} ms): the {k.replace('_', ' ')} "
               "over the constant / paired SE [rad/s] / quieter",
               f"{s[f'locked_{k}_mean_ratio']:.3f} / {s[f'locked_{k}_diff_se_rad_s']:.4f} / "
               f"{100 * s[f'locked_{k}_quieter_share']:.0f}%"]
              for k in COMMANDS[1:]],
            *[[f"the member's optimum on shifts that vary {n} alone (mean over members of the ratio of the means)",
               f"{s[f'only_{_slug(n)}_optimum_mean_ratio']:.3f}"] for n in SHIFT_VARIATION],
            ["engagements", s["runs"]]]))
    return s
