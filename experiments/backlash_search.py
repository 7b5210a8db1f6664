"""Can a shaped profile beat constant pressure on the backlash model? ``dctctrl run backlash_search [--quick]``.

A shaped optimum should ring less, on the backlash model, than the constant
pressure of equal or longer engagement time, by more than twice the combined
standard error of the two ensemble means. With the calibrated (near-elastic)
contacts it does not (``dctctrl compare``). This study asks whether any profile
does, by searching on the backlash ensemble itself (:mod:`dctctrl.ensemble_search`).

For each constant pressure of :data:`PRESSURES_PA`, on the backlash model with the
calibrated contacts:

1. the constant's ensemble (members ``0 .. 15``, as ``dctctrl compare``); the
   bound is its fastest member's engagement time, so that a candidate engages
   no later than every member of the constant;
2. the no-backlash optimum of the shipped front for that constant's bound
   (``controllers/optimal/<model>/front.json``): its ensemble, and a candidate of
   the search;
3. the search: release profiles screened on members ``100 ..``, the best three
   confirmed on members ``200 ..``, the confirmed best reported on members ``0 .. 15``.

The margin of a profile against the constant is the constant's mean less the
profile's, over the combined standard error: above 2 the profile is significantly
quieter. Writes ``backlash_search.csv`` (every evaluation), ``backlash_search.md``,
``backlash_search.png`` and the reported profiles in ``profiles/`` (each runs with
``dctctrl simulate --profile F --backlash --neighbours 16``).

Quick mode: constant 5 MPa only, two candidates, two members per stage, at
:data:`dctctrl.studies.QUICK_OPTIONS`.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import matplotlib.pyplot as plt

from dctctrl import ensemble_search as S
from dctctrl import ocp, optimize, params, profiles, report, studies
from dctctrl.resources import package_dir

#: The constant pressures searched against [Pa] (the fast end, where the rattle is loudest).
PRESSURES_PA = (10e6, 5e6, 3e6)
VARIANT = "backlash"


def shipped_optimum(p, max_time_s: float):
    """``(name, profile)`` of the shipped front's verified optimum for the bound within 1% of ``max_time_s`` [s],
    or None (no such point, or a front of other parameter values)."""
    points = optimize.current_front(package_dir("dctctrl.controllers") / "optimal" / p.name / "front.json", p)
    point = min(points or [], key=lambda q: abs(q["max_time_s"] - max_time_s), default=None)
    if point is None or abs(point["max_time_s"] - max_time_s) > 0.01 * max_time_s or not point["verified"]:
        return None
    return f"optimal_T{1e3 * point['max_time_s']:.2f}ms", profiles.load_profile(point["profile"])


def run(out: Path, quick: bool = False) -> dict:
    p = params.reference()
    opts = studies.QUICK_OPTIONS if quick else replace(studies.FULL_OPTIONS, compiled=True)
    # quick: in this process, where one simulator per profile shape serves every evaluation
    sizes = dict(n_candidates=2, n_screen=2, n_confirm=2, n_report=2, workers=1) if quick else {}
    workers = sizes.get("workers", 2)
    n_report = sizes.get("n_report", 16)
    out = Path(out)
    (out / "profiles").mkdir()
    rows, results = [], []
    for pa in (5e6,) if quick else PRESSURES_PA:
        name = f"constant_{pa / 1e6:g}MPa"
        studies.log(f"backlash_search: {name}")
        const = S.evaluate(p, profiles.constant(pa), VARIANT, opts, n_report, 0, name, workers)
        bound = const.fastest_engagement_s
        nb_time = ocp.constant_run(p, pa).engagement_time_s
        found = shipped_optimum(p, nb_time)
        optimum = S.evaluate(p, found[1], VARIANT, opts, n_report, 0, found[0], workers) if found else None
        srch = S.search(p, bound, VARIANT, opts, extra=[found] if found else [], progress=studies.log, **sizes)
        entry = {"constant": name, "pressure_pa": pa, "bound_s": bound, "constant_eval": const.row(),
                 "no_backlash_optimum": None, "search_best": None}
        for key, ev in (("no_backlash_optimum", optimum), ("search_best", srch.best)):
            if ev is not None:
                entry[key] = _versus(ev, const)
        polished = None
        if srch.best is not None:
            toml = out / "profiles" / f"{name}_bound_{srch.best.name}.toml"
            toml.write_text(f"# backlash_search: the quietest release profile within {1e3 * bound:.2f} ms "
                            f"(the fastest member of {name}), {p.name}\n" + srch.best.profile.to_toml())
            entry["profile"] = str(toml.relative_to(out))
            polished, entry["polished"] = _polish(p, srch.best.profile, nb_time, const, opts, n_report, quick, out, name,
                                                  workers)
        results.append((entry, const, optimum, srch, polished))
        rows += [{"constant": name, **r} for r in [{"stage": "constant", **const.row()}]
                 + ([{"stage": "no-backlash optimum", **optimum.row()}] if optimum else []) + srch.rows()
                 + ([{"stage": "polished", **polished.row()}] if polished else [])]
    keys = ["constant", "stage", "name", "first_member", "members", "engagement_time_s", "clonk_max_rad_s",
            "clonk_sem_rad_s", "feasible", "times_s", "pressures_pa"]
    report.write_csv(out / "backlash_search.csv", keys, [[_cell(r.get(k)) for k in keys] for r in rows])
    _plot(results, out / "backlash_search.png", p.name)
    entries = [e for e, *_ in results]
    (out / "backlash_search.md").write_text(_markdown(entries, p.name, n_report))
    return {"model": p.name, "variant": VARIANT, "quick": quick, "options": studies.options_dict(opts),
            "margin_se": studies.SIGNIFICANT_SE, "bounds": entries}


def _polish(p, start, max_time_s: float, const: S.Evaluation, opts, n: int, quick: bool, out: Path, name: str,
            workers: int = 2):
    """The no-backlash optimum of ``max_time_s`` [s] from the search's best, verified, and its ensembles.

    The trust region of :mod:`dctctrl.ocp` is a local method: started from the release
    profile it stays near the engagement time of the start, where the ensemble clonk is low,
    instead of the fast, phase-cancelling optimum of the front. Its ensembles (members
    ``0 .. n-1``) with the calibrated and the damped contacts are compared with the constant's.
    """
    prob = ocp.EngagementOCP(p, max_time_s, ocp.HybridShooting(knots=6) if quick else ocp.HybridShooting())
    sol = prob.solve(ocp.Objective("clonk", max_time_s=max_time_s), start, max_iter=2 if quick else 40)
    ver = ocp.verify(p, sol)
    ev = S.evaluate(p, sol.profile, VARIANT, opts, n, 0, f"{name} polished", workers)
    damped_p = params.replace(p, dict(studies.DAMPED_CONTACTS))
    damped = S.evaluate(damped_p, sol.profile, VARIANT, opts, n, 0, "damped", workers)
    damped_const = S.evaluate(damped_p, const.profile, VARIANT, opts, n, 0, "damped constant", workers)
    toml = out / "profiles" / f"{name}_bound_polished.toml"
    toml.write_text(f"# backlash_search: the no-backlash optimum within {1e3 * max_time_s:.2f} ms started from the "
                    f"search's best for {name}, {p.name}; verified: {str(ver.verified).lower()}\n"
                    + sol.profile.to_toml())
    studies.log(f"polished: no backlash {1e3 * ver.engagement_time_s:.2f} ms, clonk {ver.clonk_max_rad_s:.4f}; "
                f"backlash {ev.clonk_max_rad_s:.3f} +- {ev.clonk_sem_rad_s:.3f}; damped {damped.clonk_max_rad_s:.3f} "
                f"+- {damped.clonk_sem_rad_s:.3f} against {damped_const.clonk_max_rad_s:.3f}")
    return ev, {**_versus(ev, const),
                "no_backlash": {"engagement_time_s": ver.engagement_time_s, "clonk_max_rad_s": ver.clonk_max_rad_s,
                                "verified": ver.verified, "solver_status": sol.status},
                "damped": {**_versus(damped, damped_const), "constant": damped_const.row()},
                "profile": str(toml.relative_to(out))}


def _versus(ev: S.Evaluation, const: S.Evaluation) -> dict:
    """``ev``'s row with its margin against ``const`` [combined SE] and whether that is significant."""
    margin = S.margin_se(ev, const)
    return {**ev.row(), "margin_se": margin, "significant": margin > studies.SIGNIFICANT_SE}


def _cell(v):
    if isinstance(v, list):
        return " ".join(f"{x:.6g}" for x in v)
    if isinstance(v, float):
        return f"{v:.6g}"
    return "" if v is None else str(v)


def _fmt(ev: dict | None) -> str:
    if ev is None:
        return "-"
    return (f"{ev['name']}: {1e3 * ev['engagement_time_s']:.2f} ms, {ev['clonk_max_rad_s']:.3f} +- "
            f"{ev['clonk_sem_rad_s']:.3f} ({ev['margin_se']:+.1f} SE)")


def _markdown(entries: list, model: str, n: int) -> str:
    rows = [[e["constant"], f"{1e3 * e['bound_s']:.2f}",
             f"{e['constant_eval']['clonk_max_rad_s']:.3f} +- {e['constant_eval']['clonk_sem_rad_s']:.3f}",
             _fmt(e["no_backlash_optimum"]), _fmt(e["search_best"]), _fmt(e.get("polished"))] for e in entries]
    polished = [[e["constant"], f"{1e3 * q['no_backlash']['engagement_time_s']:.2f}",
                 f"{q['no_backlash']['clonk_max_rad_s']:.4f}", "yes" if q["no_backlash"]["verified"] else "no",
                 f"{q['damped']['clonk_max_rad_s']:.3f} +- {q['damped']['clonk_sem_rad_s']:.3f}",
                 f"{q['damped']['constant']['clonk_max_rad_s']:.3f} +- {q['damped']['constant']['clonk_sem_rad_s']:.3f}",
                 f"{q['damped']['margin_se']:+.1f}"] for e in entries if (q := e.get("polished"))]
    verdicts = []
    for e in entries:
        for key, what in (("no_backlash_optimum", "the front's no-backlash optimum"),
                          ("search_best", "the search's best"),
                          ("polished", "the no-backlash optimum from the search's best")):
            ev = e.get(key)
            if ev is not None:
                verdicts.append(f"* {e['constant']}: {what} is {'' if ev['significant'] else 'not '}significantly "
                                f"quieter ({ev['margin_se']:+.1f} SE)")
    return (f"# Shaped against constant on the backlash model: {model}\n\n"
            f"Backlash model, calibrated contacts; every figure is the mean +- SEM over the {n} members 0..{n - 1} "
            "(the ensemble of dctctrl compare), which the search's selection did not see. Bound: the constant's "
            "fastest member's engagement time; the margin is the constant's mean less the profile's, in combined "
            f"standard errors (significant above {studies.SIGNIFICANT_SE:g}).\n\n"
            + report.markdown_table(["constant", "bound [ms]", "constant clonk [rad/s]",
                                     "front's no-backlash optimum (margin)", "search best (margin)",
                                     "no-backlash optimum from the search best (margin)"], rows)
            + "\nThe no-backlash optimum from the search best without backlash, and with the damped contacts "
            "(`models/reference_damped_contacts.toml`) against the constant:\n\n"
            + report.markdown_table(["constant", "no backlash [ms]", "no backlash clonk [rad/s]", "verified",
                                     "damped clonk [rad/s]", "damped constant [rad/s]", "damped margin [SE]"],
                                    polished)
            + "\n" + "\n".join(verdicts) + "\n\n![engagement time against clonk](backlash_search.png)\n\n"
            "Data: [backlash_search.csv](backlash_search.csv); profiles in [profiles/](profiles/).\n")


def _plot(results, path: Path, model: str) -> None:
    fig, (ax, axp) = plt.subplots(1, 2, figsize=(11, 4.4))
    for i, (entry, const, optimum, srch, polished) in enumerate(results):
        color = f"C{i}"
        screened = [e for e in srch.screened if e.engagement_time_s <= srch.max_time_s]
        ax.plot([1e3 * e.engagement_time_s for e in screened], [e.clonk_max_rad_s for e in screened], ".",
                color=color, alpha=0.35, label=f"{entry['constant']}: screened (8 members)" if i == 0 else None)
        for ev, marker, label in ((const, "s", entry["constant"]), (optimum, "^", "front's no-backlash optimum"),
                                  (srch.best, "*", "search best"), (polished, "P", "no-backlash optimum from it")):
            if ev is None:
                continue
            ax.errorbar(1e3 * ev.engagement_time_s, ev.clonk_max_rad_s, yerr=ev.clonk_sem_rad_s, fmt=marker,
                        color=color, ms=9 if marker == "*" else 6, capsize=3, label=f"{entry['constant']}: {label}")
        for ev, ls, label in ((srch.best, "-", "search best"), (polished, "--", "no-backlash optimum from it"),
                              (optimum, ":", "front's no-backlash optimum")):
            if ev is not None:
                t = [1e-3 * k for k in range(0, int(1e3 * srch.max_time_s) + 2)]
                axp.plot([1e3 * x for x in t], [v / 1e6 for v in ev.profile.value(t)], ls, color=color,
                         label=f"{entry['constant']} bound: {label}")
        axp.axhline(entry["pressure_pa"] / 1e6, color=color, lw=0.6, ls="-.")
    ax.set_xlabel("engagement time, slowest member [ms]")
    ax.set_ylabel("clonk max, ensemble mean [rad/s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    axp.set_xlabel("time since command [ms]")
    axp.set_ylabel("line pressure command [MPa] (dash-dot: the constant)")
    axp.grid(alpha=0.3)
    axp.legend(fontsize=6)
    fig.suptitle(f"Backlash model (calibrated contacts), {model}: constant, no-backlash optimum and search best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
