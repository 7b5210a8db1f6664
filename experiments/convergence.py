"""Convergence study: engagement time and clonk under tightening solver tolerances (brief, section 4).

Run: ``dctctrl run convergence [--quick]``. Each case (variant, constant line
pressure, chamfer +) is simulated at three (full mode: four) tolerance levels, each a fresh
:class:`Simulator` (the tolerances are baked into its integrators):

* base: rtol 1e-6, atol 1e-8;
* 10x tighter: rtol 1e-7, atol 1e-9;
* 100x tighter: rtol 1e-8, atol 1e-10 (the simulator's default);
* full mode only, a diagnostic fourth level 1000x tighter: rtol 1e-9, atol 1e-11.

Reported: the relative change of the engagement time, the clonk max (and every
element) and the lock-up impulse against the tightest run (1000x in full mode,
100x in quick mode), and the change of each 10x tightening step. Targets (brief,
section 4), checked without asserting: tightening the tolerances 10x moves the
engagement time by < 0.5 % and the clonk metric by < 5 %. "Holds at base" uses
the step base -> 10x, "holds at 10x" the step 10x -> 100x, "holds at 100x" (full
mode) the step 100x -> 1000x. Writes ``convergence.csv``, ``convergence.md`` and
``convergence.png`` (relative change against rtol, log-log).

Because the backlash rattle after lock-up is chaotic (docs/simulation.md, section
12.1), the study also separates solver error from dynamics:

* at the default tolerances, a second run 1e-9 apart in line pressure: the clonk
  change it causes, the finite-time Lyapunov exponent and the predictability horizon
  (:func:`dctctrl.studies.predictability`);
* at every level, an ensemble of runs with the line pressure scaled by ``1 + k 1e-5``
  (:func:`dctctrl.studies.ensemble`; 32 members with backlash, 4 without): the
  ensemble mean of the clonk under each 10x tightening, against the target and
  twice its standard error;
* a control case, the backlash model with damped contacts
  (:data:`dctctrl.studies.DAMPED_CONTACTS`), whose single trajectory converges.

Also writes ``neighbours.csv`` (every member's clonk) and ``predictability.png``.

Quick mode: 10 MPa, no-backlash only, ensembles of 2, the damped control at
10 MPa. Full mode: 2 and 10 MPa, both variants (about 20 min on 2 cores).
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dctctrl import params, profiles, report
from dctctrl import studies as E
from dctctrl.linear import analyse
from dctctrl.simulate import Options



LEVELS = (("base", 1e-6, 1e-8), ("10x", 1e-7, 1e-9), ("100x", 1e-8, 1e-10))
EXTRA_LEVEL = ("1000x", 1e-9, 1e-11)
CASES = (("no-backlash", 2), ("no-backlash", 10), ("backlash", 2), ("backlash", 10))
QUICK_CASES = (("no-backlash", 10),)
#: Runs per case and level: the nominal one and neighbours whose line pressure differs by
#: a relative 1e-5, 2e-5, ... (:data:`dctctrl.studies.ENSEMBLE_STEP`). The backlash clonk
#: spreads by about 10 % over neighbours, so 32 members put its mean to about 2 %.
MEMBERS = {"no-backlash": 4, "backlash": 32}
QUICK_MEMBERS = 2
WORKERS = min(2, os.cpu_count() or 1)
#: The control case with damped contacts (:data:`dctctrl.studies.DAMPED_CONTACTS`).
DAMPED_CASES = (("backlash", 2), ("backlash", 10))
QUICK_DAMPED_CASES = (("backlash", 10),)
TARGET_ENGAGEMENT = 0.005
TARGET_CLONK = 0.05
FLOOR = 1e-12  # plotted in place of an exact zero on the log axis


def _rel(a: float, ref: float) -> float:
    return abs(a - ref) / max(abs(ref), 1e-300)


def _step(ma: dict, mb: dict) -> dict:
    """Relative changes between two runs' measures, and whether each meets its target."""
    dt = _rel(ma["engagement_time_ms"], mb["engagement_time_ms"])
    dc = _rel(ma["clonk_max_rad_s"], mb["clonk_max_rad_s"])
    de = max(_rel(a, b) for a, b in zip(ma["clonk_elements_rad_s"], mb["clonk_elements_rad_s"]))
    return {"rel_change_engagement": dt, "rel_change_clonk_max": dc, "max_rel_change_clonk_element": de,
            "engagement_ok": bool(dt < TARGET_ENGAGEMENT), "clonk_ok": bool(dc < TARGET_CLONK),
            "clonk_elements_ok": bool(de < TARGET_CLONK)}


def _flatten(nb: dict) -> dict:
    """:func:`dctctrl.studies.neighbours` with the clonk statistics as top-level ``clonk_max_<stat>`` keys."""
    stats = nb.pop("clonk_max_rad_s")
    return {**nb, **{f"clonk_max_{k}": v for k, v in stats.items() if k != "n"}}


def _ensemble_steps(neighbours: list, cases) -> list:
    """The ensemble mean clonk under each 10x tightening, against the target and its standard error."""
    steps = []
    for variant, mpa in cases:
        mine = [e for e in neighbours if e["variant"] == variant and e["pressure_mpa"] == mpa]
        for a, b in zip(mine[:-1], mine[1:]):
            d = _rel(a["clonk_max_mean"], b["clonk_max_mean"])
            noise = 2 * np.hypot(a["clonk_max_sem"], b["clonk_max_sem"]) / b["clonk_max_mean"]
            steps.append({"variant": variant, "pressure_mpa": mpa, "step": f"{a['level']} -> {b['level']}",
                          "rel_change_mean_clonk_max": d, "two_sem_rel": float(noise),
                          "ok": bool(d < TARGET_CLONK), "within_noise": bool(d <= noise)})
    return steps


def _damped_control(p, cases) -> list:
    """The backlash model with damped contacts: does one trajectory converge when the rattle dies out?"""
    pd = params.replace(p, E.DAMPED_CONTACTS)
    out = []
    for variant, mpa in cases:
        ms = [E.measures(E.run_one(pd, 1e6 * mpa, variant, Options(rtol=rtol, atol=atol),
                                   label=f"damped contacts, {variant} {mpa:g} MPa, {level}").result)
              for level, rtol, atol in LEVELS]
        for (la, _, _), (lb, _, _), ma, mb in zip(LEVELS[:-1], LEVELS[1:], ms[:-1], ms[1:]):
            out.append({"variant": variant, "pressure_mpa": mpa, "step": f"{la} -> {lb}",
                        "clonk_max_rad_s": mb["clonk_max_rad_s"], **_step(ma, mb)})
    return out


def _max_modal_damping(p) -> float:
    """Largest damping ratio of the backlash model's elastic modes (all lashes in contact)."""
    return max(m.damping_ratio for m in analyse(p, "backlash")[2].modes)


def run(out: Path, quick: bool = False) -> dict:
    p = params.reference()
    cases = QUICK_CASES if quick else CASES
    levels = LEVELS if quick else LEVELS + (EXTRA_LEVEL,)
    n_members = {v: QUICK_MEMBERS for v in MEMBERS} if quick else MEMBERS
    default = next(lv for lv in levels if lv[1] == Options().rtol)
    E.log(f"convergence: {len(cases)} case(s) x {len(levels)} tolerance levels, ensembles of "
          + ", ".join(f"{n} ({v})" for v, n in n_members.items()))
    runs, neighbours, divergences, predictability = {}, [], {}, []
    for variant, mpa in cases:
        prof = profiles.constant(1e6 * mpa)
        for level, rtol, atol in levels:
            opts = Options(rtol=rtol, atol=atol)
            lab = f"{variant} {mpa:g} MPa, {level} (rtol {rtol:g})"
            ens = E.ensemble(p, prof, variant, opts, n_members[variant], label=lab, workers=WORKERS)
            runs[(variant, mpa, level)] = (ens[0], E.measures(ens[0].result))
            neighbours.append({"variant": variant, "pressure_mpa": mpa, "level": level, "rtol": rtol,
                               **_flatten(E.neighbours([c.result for c in ens]))})
            if level == default[0]:
                (pair,) = E.run_scaled(p, prof, variant, opts, +1, [1 + E.PREDICTABILITY_STEP],
                                       [f"{lab}, 1e-9 pair"])
                div = E.predictability(ens[0].result, pair.result)
                divergences[(variant, mpa)] = div
                predictability.append({
                    "variant": variant, "pressure_mpa": mpa, "level": level, "rtol": rtol,
                    "lyapunov_1_s": div.lyapunov_1_s,
                    "horizon_ms": None if np.isinf(div.horizon_s) else 1e3 * div.horizon_s,
                    "rel_change_clonk_max": _rel(pair.result.clonk().max_rad_s, ens[0].result.clonk().max_rad_s)})

    rows, entries, steps = [], [], []
    for variant, mpa in cases:
        ref = runs[(variant, mpa, levels[-1][0])][1]
        for level, rtol, atol in levels:
            c, m = runs[(variant, mpa, level)]
            d_t = _rel(m["engagement_time_ms"], ref["engagement_time_ms"])
            d_c = _rel(m["clonk_max_rad_s"], ref["clonk_max_rad_s"])
            d_el = [_rel(a, b) for a, b in zip(m["clonk_elements_rad_s"], ref["clonk_elements_rad_s"])]
            d_i = _rel(m["lockup_impulse_nms"], ref["lockup_impulse_nms"])
            entries.append({"variant": variant, "pressure_mpa": mpa, "level": level, "rtol": rtol, "atol": atol,
                            "engagement_time_ms": m["engagement_time_ms"], "clonk_max_rad_s": m["clonk_max_rad_s"],
                            "clonk_elements_rad_s": m["clonk_elements_rad_s"],
                            "lockup_impulse_nms": m["lockup_impulse_nms"],
                            "rel_change_engagement": d_t, "rel_change_clonk_max": d_c,
                            "rel_change_clonk_elements": d_el, "rel_change_impulse": d_i,
                            "energy_residual_rel": m["energy_residual_rel"], "wall_s": c.wall_s})
            rows.append([variant, f"{mpa:g}", level, f"{rtol:g}", f"{atol:g}", f"{m['engagement_time_ms']:.6f}",
                         f"{m['clonk_max_rad_s']:.6g}"] + [f"{v:.6g}" for v in m["clonk_elements_rad_s"]]
                        + [f"{m['lockup_impulse_nms']:.6g}", f"{d_t:.3e}", f"{d_c:.3e}"]
                        + [f"{v:.3e}" for v in d_el] + [f"{d_i:.3e}", f"{m['energy_residual_rel']:.3g}",
                                                        f"{c.wall_s:.1f}"])
        for (la, _, _), (lb, _, _) in zip(levels[:-1], levels[1:]):
            steps.append({"variant": variant, "pressure_mpa": mpa, "step": f"{la} -> {lb}",
                          **_step(runs[(variant, mpa, la)][1], runs[(variant, mpa, lb)][1])})
    header = (["variant", "pressure_mpa", "level", "rtol", "atol", "engagement_time_ms", "clonk_max [rad/s]"]
              + [f"clonk_SH{k} [rad/s]" for k in range(1, 5)] + ["lockup_impulse [N m s]",
                                                                  "rel_change_engagement", "rel_change_clonk_max"]
              + [f"rel_change_clonk_SH{k}" for k in range(1, 5)] + ["rel_change_impulse", "energy_residual_rel",
                                                                     "wall_s"])
    report.write_csv(out / "convergence.csv", header, rows)

    def holds(level_from):
        sel = [s for s in steps if s["step"].startswith(level_from)]
        return {"engagement": all(s["engagement_ok"] for s in sel), "clonk_max": all(s["clonk_ok"] for s in sel),
                "clonk_every_element": all(s["clonk_elements_ok"] for s in sel)}

    targets = {"engagement_rel": TARGET_ENGAGEMENT, "clonk_rel": TARGET_CLONK,
               "holds_at_base": holds("base"), "holds_at_10x": holds("10x")}
    if len(levels) > 3:
        targets["holds_at_100x"] = holds("100x")
    ref_level = levels[-1]
    ensemble_steps = _ensemble_steps(neighbours, cases)
    damped = _damped_control(p, QUICK_DAMPED_CASES if quick else DAMPED_CASES)
    zeta_max = {"reference": _max_modal_damping(p),
                "damped_contacts": _max_modal_damping(params.replace(p, E.DAMPED_CONTACTS))}
    report.write_csv(out / "neighbours.csv",
                     ["variant", "pressure_mpa", "level", "rtol", "member", "pressure_scale", "clonk_max [rad/s]"],
                     [[e["variant"], f"{e['pressure_mpa']:g}", e["level"], f"{e['rtol']:g}", k,
                       f"{1 + k * e['pressure_step_rel']:.10f}", f"{v:.6g}"]
                      for e in neighbours for k, v in enumerate(e["clonk_max_members_rad_s"])])
    _plot_predictability(out / "predictability.png", cases, default, neighbours, divergences, p.name, quick)

    # figure: relative change against the tightest run, log-log
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    for i, (variant, mpa) in enumerate(cases):
        sel = [e for e in entries
               if e["variant"] == variant and e["pressure_mpa"] == mpa and e["level"] != ref_level[0]]
        r = [e["rtol"] for e in sel]
        lab = f"{variant} {mpa:g} MPa"
        axes[0].loglog(r, [max(e["rel_change_engagement"], FLOOR) for e in sel], "o-", color=f"C{i}", label=lab)
        axes[1].loglog(r, [max(e["rel_change_clonk_max"], FLOOR) for e in sel], "o-", color=f"C{i}", label=lab)
        axes[1].loglog(r, [max(e["rel_change_impulse"], FLOOR) for e in sel], "x:", color=f"C{i}",
                       label=f"{lab}: lock-up impulse")
    axes[0].axhline(TARGET_ENGAGEMENT, color="r", ls="--", lw=0.8, label="target 0.5 %")
    axes[1].axhline(TARGET_CLONK, color="r", ls="--", lw=0.8, label="target 5 %")
    axes[0].set(title="engagement time",
                ylabel=f"relative change against rtol {ref_level[1]:g} / atol {ref_level[2]:g}")
    axes[1].set(title="clonk max (solid), lock-up impulse (dotted)")
    for ax in axes:
        ax.set_xlabel("rtol (atol = rtol / 100)")
        ax.grid(which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Convergence under tolerance tightening, {p.name}" + (" (quick)" if quick else ""))
    fig.tight_layout()
    fig.savefig(out / "convergence.png", dpi=110)
    plt.close(fig)

    def yn(b):
        return "yes" if b else "**no**"

    md = [f"# Convergence study, {p.name}\n\n",
          "Chamfer +, constant line pressure, output grid 10 us, event tolerance 1e-12 s. Each level is a fresh "
          f"simulator. Relative changes are against the tightest level, {ref_level[0]} (rtol {ref_level[1]:g}, "
          f"atol {ref_level[2]:g})"
          + ("; 1000x is a diagnostic level beyond the three of the brief" if len(levels) > 3 else "")
          + ".\n\n",
          report.markdown_table(
              ["variant", "p [MPa]", "level", "rtol", "engagement [ms]", "clonk max [rad/s]", "lock-up impulse [N m s]",
               "d engagement", "d clonk max", "d clonk SH1..SH4", "d impulse", "wall [s]"],
              [[e["variant"], f"{e['pressure_mpa']:g}", e["level"], f"{e['rtol']:g}", f"{e['engagement_time_ms']:.5f}",
                f"{e['clonk_max_rad_s']:.5g}", f"{e['lockup_impulse_nms']:.5g}", f"{e['rel_change_engagement']:.2e}",
                f"{e['rel_change_clonk_max']:.2e}", ", ".join(f"{v:.1e}" for v in e["rel_change_clonk_elements"]),
                f"{e['rel_change_impulse']:.2e}", f"{e['wall_s']:.1f}"] for e in entries]),
          "\n## 10x tightening steps against the targets\n\n",
          f"Targets: engagement time < {100 * TARGET_ENGAGEMENT:g} %, clonk < {100 * TARGET_CLONK:g} %.\n\n",
          report.markdown_table(
              ["variant", "p [MPa]", "step", "d engagement", "ok", "d clonk max", "ok", "max d clonk element", "ok"],
              [[s["variant"], f"{s['pressure_mpa']:g}", s["step"], f"{s['rel_change_engagement']:.2e}",
                yn(s["engagement_ok"]), f"{s['rel_change_clonk_max']:.2e}", yn(s["clonk_ok"]),
                f"{s['max_rel_change_clonk_element']:.2e}", yn(s["clonk_elements_ok"])] for s in steps]),
          "\n",
          f"* At the base tolerances (step base -> 10x): engagement {yn(targets['holds_at_base']['engagement'])}, "
          f"clonk max {yn(targets['holds_at_base']['clonk_max'])}, every clonk element "
          f"{yn(targets['holds_at_base']['clonk_every_element'])}.\n",
          f"* At 10x tighter (step 10x -> 100x): engagement {yn(targets['holds_at_10x']['engagement'])}, "
          f"clonk max {yn(targets['holds_at_10x']['clonk_max'])}, every clonk element "
          f"{yn(targets['holds_at_10x']['clonk_every_element'])}.\n",
          *([f"* At 100x tighter (step 100x -> 1000x): engagement {yn(targets['holds_at_100x']['engagement'])}, "
             f"clonk max {yn(targets['holds_at_100x']['clonk_max'])}, every clonk element "
             f"{yn(targets['holds_at_100x']['clonk_every_element'])}.\n"] if "holds_at_100x" in targets else []),
          "\n![convergence](convergence.png)\n\nData: [convergence.csv](convergence.csv)\n",
          *_neighbours_md(predictability, neighbours, ensemble_steps, damped, zeta_max)]
    (out / "convergence.md").write_text("".join(md))
    return {"model": p.name, "quick": quick, "levels": [{"name": n, "rtol": r, "atol": a} for n, r, a in levels],
            "cases": entries, "steps": steps, "targets": targets, "predictability": predictability,
            "neighbours": neighbours,
            "ensemble_steps": ensemble_steps, "damped_contacts": {"values": E.DAMPED_CONTACTS, "steps": damped,
                                                                   "max_modal_damping_ratio": zeta_max}}


def _plot_predictability(path, cases, default, neighbours, divergences, name, quick) -> None:
    """Left: separation of two runs 1e-9 apart after lock-up. Right: the clonk of every ensemble member."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    for i, (variant, mpa) in enumerate(cases):
        div = divergences[(variant, mpa)]
        lab = f"{variant} {mpa:g} MPa"
        axes[0].semilogy(1e3 * div.t_s, np.maximum(div.distance, FLOOR), lw=0.6, color=f"C{i}",
                         label=f"{lab}: lambda {div.lyapunov_1_s:.0f} 1/s")
        mine = [e for e in neighbours if e["variant"] == variant and e["pressure_mpa"] == mpa]
        ref = mine[-1]["clonk_max_mean"]
        for e in mine:
            x = [e["rtol"]] * len(e["clonk_max_members_rad_s"])
            axes[1].semilogx(x, np.array(e["clonk_max_members_rad_s"]) / ref, ".", color=f"C{i}", alpha=0.4)
        axes[1].errorbar([e["rtol"] for e in mine], [e["clonk_max_mean"] / ref for e in mine],
                         yerr=[e["clonk_max_sem"] / ref for e in mine], fmt="o-", color=f"C{i}", capsize=3,
                         label=f"{lab}: mean +- s.e.m.")
    axes[0].set(title=f"separation of two runs 1e-9 apart in line pressure (rtol {default[1]:g})",
                xlabel="time after lock-up [ms]", ylabel="max |d omega| over propshaft elements [rad/s]")
    axes[1].axhspan(1 - TARGET_CLONK, 1 + TARGET_CLONK, color="g", alpha=0.1, label="+-5 % of the tightest mean")
    axes[1].set(title=f"clonk max of each ensemble member (pressure steps of {E.ENSEMBLE_STEP:g})",
                xlabel="rtol (atol = rtol / 100)", ylabel="clonk max / tightest level's mean")
    for ax in axes:
        ax.grid(which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Predictability after lock-up, {name}" + (" (quick)" if quick else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _neighbours_md(predictability, neighbours, ensemble_steps, damped, zeta_max) -> list[str]:
    def yn(b):
        return "yes" if b else "**no**"

    return [
        "\n## Solver error or the dynamics?\n\n",
        "### Two runs 1e-9 apart in line pressure\n\n",
        "A 1e-9 change of the line pressure is far below any physical tolerance. Where it moves the clonk as much "
        "as tightening the tolerances does, the change is the dynamics, not the solver. The separation of the two "
        "runs after lock-up (largest element-speed difference, rigid body removed) is fitted on its envelope "
        "until it reaches 5 % of the clonk max (the horizon): lambda is the finite-time Lyapunov exponent. Beyond "
        "the horizon no tolerance fixes one trajectory.\n\n",
        report.markdown_table(
            ["variant", "p [MPa]", "rtol", "d clonk max from 1e-9 pressure", "lambda [1/s]", "horizon [ms]"],
            [[e["variant"], f"{e['pressure_mpa']:g}", f"{e['rtol']:g}", f"{e['rel_change_clonk_max']:.2e}",
              f"{e['lyapunov_1_s']:.0f}", "> 100" if e["horizon_ms"] is None else f"{e['horizon_ms']:.1f}"]
             for e in predictability]),
        f"\n### Ensembles: line pressure scaled by 1 + k {E.ENSEMBLE_STEP:g}\n\n",
        "Where one trajectory is unpredictable, the reproducible quantity is the clonk's distribution over "
        "neighbouring runs. The ensemble step is large enough that chaotic members part within a few ms of "
        "lock-up (a 1e-9 step shares the first 10-25 ms and biases each ensemble), and small enough that the "
        "pressure trend of the clonk does not show.\n\n",
        report.markdown_table(
            ["variant", "p [MPa]", "level", "rtol", "members", "clonk max mean [rad/s]", "std", "s.e.m.",
             "engagement spread"],
            [[e["variant"], f"{e['pressure_mpa']:g}", e["level"], f"{e['rtol']:g}", e["n"],
              f"{e['clonk_max_mean']:.4g}", f"{e['clonk_max_std']:.2g}", f"{e['clonk_max_sem']:.2g}",
              f"{e['engagement_spread_rel']:.1e}"] for e in neighbours]),
        "\nThe ensemble mean under 10x tightening:\n\n",
        report.markdown_table(
            ["variant", "p [MPa]", "step", "d mean clonk max", "< 5 %", "2 s.e.m. (noise)", "within noise"],
            [[s["variant"], f"{s['pressure_mpa']:g}", s["step"], f"{s['rel_change_mean_clonk_max']:.2e}",
              yn(s["ok"]), f"{s['two_sem_rel']:.2e}", yn(s["within_noise"])] for s in ensemble_steps]),
        "\n## Control case: the backlash model with damped contacts\n\n",
        "The calibration to the paper's Table 1 (13 of the 20 damping ratios of its backlash column are below "
        "0.1 %) leaves the lash contacts almost undamped, so the unloaded gear-2 branch rattles in its dog-teeth "
        "and mesh lash for the whole clonk window. With the contact damping raised to "
        + ", ".join(f"{k} = {v:g}" for k, v in E.DAMPED_CONTACTS.items())
        + f" the largest modal damping ratio of the backlash model goes from {100 * zeta_max['reference']:.3g} % "
        f"to {100 * zeta_max['damped_contacts']:.3g} %. One trajectory under tightening:\n\n",
        report.markdown_table(
            ["variant", "p [MPa]", "step", "clonk max [rad/s]", "d engagement", "ok", "d clonk max", "ok",
             "max d clonk element", "ok"],
            [[s["variant"], f"{s['pressure_mpa']:g}", s["step"], f"{s['clonk_max_rad_s']:.4g}",
              f"{s['rel_change_engagement']:.2e}", yn(s["engagement_ok"]), f"{s['rel_change_clonk_max']:.2e}",
              yn(s["clonk_ok"]), f"{s['max_rel_change_clonk_element']:.2e}", yn(s["clonk_elements_ok"])]
             for s in damped]),
        "\n![predictability](predictability.png)\n\nData: [neighbours.csv](neighbours.csv)\n"]
