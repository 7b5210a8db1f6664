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

Quick mode: 10 MPa, no-backlash only. Full mode: 2 and 10 MPa, both variants.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from dctctrl import params, report
from dctctrl import studies as E
from dctctrl.simulate import Options



LEVELS = (("base", 1e-6, 1e-8), ("10x", 1e-7, 1e-9), ("100x", 1e-8, 1e-10))
EXTRA_LEVEL = ("1000x", 1e-9, 1e-11)
CASES = (("no-backlash", 2), ("no-backlash", 10), ("backlash", 2), ("backlash", 10))
QUICK_CASES = (("no-backlash", 10),)
TARGET_ENGAGEMENT = 0.005
TARGET_CLONK = 0.05
FLOOR = 1e-12  # plotted in place of an exact zero on the log axis


def _rel(a: float, ref: float) -> float:
    return abs(a - ref) / max(abs(ref), 1e-300)


def run(out: Path, quick: bool = False) -> dict:
    p = params.reference()
    cases = QUICK_CASES if quick else CASES
    levels = LEVELS if quick else LEVELS + (EXTRA_LEVEL,)
    E.log(f"convergence: {len(cases)} case(s) x {len(levels)} tolerance levels")
    runs = {}
    for variant, mpa in cases:
        for level, rtol, atol in levels:
            c = E.run_one(p, 1e6 * mpa, variant, Options(rtol=rtol, atol=atol),
                          label=f"{variant} {mpa:g} MPa, {level} (rtol {rtol:g})")
            runs[(variant, mpa, level)] = (c, E.measures(c.result))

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
            ma, mb = runs[(variant, mpa, la)][1], runs[(variant, mpa, lb)][1]
            dt = _rel(ma["engagement_time_ms"], mb["engagement_time_ms"])
            dc = _rel(ma["clonk_max_rad_s"], mb["clonk_max_rad_s"])
            de = max(_rel(a, b) for a, b in zip(ma["clonk_elements_rad_s"], mb["clonk_elements_rad_s"]))
            steps.append({"variant": variant, "pressure_mpa": mpa, "step": f"{la} -> {lb}",
                          "rel_change_engagement": dt, "rel_change_clonk_max": dc,
                          "max_rel_change_clonk_element": de,
                          "engagement_ok": bool(dt < TARGET_ENGAGEMENT), "clonk_ok": bool(dc < TARGET_CLONK),
                          "clonk_elements_ok": bool(de < TARGET_CLONK)})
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
          "\n![convergence](convergence.png)\n\nData: [convergence.csv](convergence.csv)\n"]
    (out / "convergence.md").write_text("".join(md))
    return {"model": p.name, "quick": quick, "levels": [{"name": n, "rtol": r, "atol": a} for n, r, a in levels],
            "cases": entries, "steps": steps, "targets": targets}
