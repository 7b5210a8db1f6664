"""Dog-chamfer alignment: which chamfer face the sleeve meets at dog indexing (the paper's lambda).

Run: ``dctctrl run chamfer_alignment [--quick]``. For each pressure and variant
the engagement is run with ``chamfer=+1`` and ``chamfer=-1`` on one simulator
(the stages before dog indexing are identical). Reported per run: engagement
time, slip at lock-up (gear minus hub speed just before the trap), lock-up
impulse, clonk max and the dog-indexing duration. Writes ``chamfer_alignment.csv``,
``chamfer_alignment.md``, ``chamfer_alignment.png`` (measures against pressure)
and ``chamfer_speeds.png`` (speeds around lock-up at the highest pressure).

Quick mode: 10 MPa, no-backlash, rtol 1e-6 / atol 1e-8. Full mode: 2, 5, 10 MPa,
both variants, default tolerances.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from dctctrl import params, report
from dctctrl import studies as E



PRESSURES_MPA = (2, 5, 10)
VARIANTS = ("no-backlash", "backlash")
QUICK_PRESSURES_MPA = (10,)
QUICK_VARIANTS = ("no-backlash",)


def _sign(c: int) -> str:
    return "+" if c > 0 else "-"


def run(out: Path, quick: bool = False) -> dict:
    p = params.reference()
    opts = E.QUICK_OPTIONS if quick else E.FULL_OPTIONS
    pressures = QUICK_PRESSURES_MPA if quick else PRESSURES_MPA
    variants = QUICK_VARIANTS if quick else VARIANTS
    E.log(f"chamfer_alignment: {', '.join(variants)} at {', '.join(f'{v:g}' for v in pressures)} MPa, "
          f"rtol {opts.rtol:g}")
    cases = {}
    for v in variants:
        for mpa in pressures:
            for c in E.run_cases(p, 1e6 * mpa, v, opts, (+1, -1)):
                c.label = f"{v} {mpa:g} MPa, chamfer {_sign(c.chamfer)}"
                cases[(v, mpa, c.chamfer)] = c

    header = ["variant", "pressure_mpa", "chamfer"] + E.MEASURE_HEADER
    rows, table, entries = [], [], []
    for (v, mpa, ch), c in cases.items():
        m = E.measures(c.result)
        entries.append({"variant": v, "pressure_mpa": mpa, "chamfer": _sign(ch), **m, "wall_s": c.wall_s})
        rows.append([v, f"{mpa:g}", _sign(ch)] + E.measure_row(m))
        table.append([v, f"{mpa:g}", _sign(ch), f"{m['engagement_time_ms']:.2f}",
                      f"{m['stage_ms']['dog_indexing']:.3f}",
                      f"{m['slip_at_lockup_rad_s']:+.2f}", f"{m['lockup_impulse_nms']:.4g}",
                      f"{m['clonk_max_rad_s']:.3g}", E.fmt(m["second_bump_ratio"], ".3f")])
    report.write_csv(out / "chamfer_alignment.csv", header, rows)

    # +/- differences per (variant, pressure)
    diffs = []
    for v in variants:
        for mpa in pressures:
            a = next(e for e in entries if e["variant"] == v and e["pressure_mpa"] == mpa and e["chamfer"] == "+")
            b = next(e for e in entries if e["variant"] == v and e["pressure_mpa"] == mpa and e["chamfer"] == "-")
            diffs.append({"variant": v, "pressure_mpa": mpa,
                          "engagement_ms_minus_vs_plus": b["engagement_time_ms"] - a["engagement_time_ms"],
                          "abs_slip_plus": abs(a["slip_at_lockup_rad_s"]),
                          "abs_slip_minus": abs(b["slip_at_lockup_rad_s"]),
                          "clonk_ratio_minus_over_plus": b["clonk_max_rad_s"] / a["clonk_max_rad_s"],
                          "impulse_ratio_minus_over_plus":
                              b["lockup_impulse_nms"] / max(a["lockup_impulse_nms"], 1e-300)})

    # figure 1: measures against pressure
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    quantities = [("engagement_time_ms", "engagement time [ms]", False),
                  ("slip_at_lockup_rad_s", "abs(slip at lock-up) [rad/s]", True),
                  ("lockup_impulse_nms", "lock-up impulse [N m s]", False),
                  ("clonk_max_rad_s", "clonk max [rad/s]", False)]
    for ax, (key, label, absval) in zip(axes.flat, quantities):
        for i, v in enumerate(variants):
            for ch, ls, mk in (("+", "-", "o"), ("-", "--", "s")):
                sel = [e for e in entries if e["variant"] == v and e["chamfer"] == ch]
                y = [abs(e[key]) if absval else e[key] for e in sel]
                ax.plot([e["pressure_mpa"] for e in sel], y, ls=ls, marker=mk, color=f"C{i}",
                        label=f"{v}, chamfer {ch}")
        ax.set(xlabel="line pressure [MPa]", ylabel=label)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"Dog-chamfer alignment, {p.name}" + (" (quick)" if quick else ""))
    fig.tight_layout()
    fig.savefig(out / "chamfer_alignment.png", dpi=110)
    plt.close(fig)

    # figure 2: speeds around lock-up at the highest pressure
    top = max(pressures)
    fig, axes = plt.subplots(len(variants), 1, figsize=(10, 3.8 * len(variants)), squeeze=False)
    for ax, v in zip(axes[:, 0], variants):
        for ch, ls in ((+1, "-"), (-1, "--")):
            r = cases[(v, top, ch)].result
            t_lock = r.lockup["t_s"]
            t_dog = next(s["start_s"] for s in r.stages if s["name"] == "dog_indexing")
            sel = (r.t >= t_dog - 5e-3) & (r.t <= t_lock + 10e-3)
            t = 1e3 * r.t[sel]
            ax.plot(t, r.signals["omega_S2"][sel], ls=ls, color="C0", label=f"sleeve/hub S2, chamfer {_sign(ch)}")
            ax.plot(t, r.signals["omega_P2"][sel], ls=ls, color="C1", label=f"gear P2, chamfer {_sign(ch)}")
            ax.axvline(1e3 * t_dog, color="0.5", ls=ls, lw=0.8)
            ax.axvline(1e3 * t_lock, color="k", ls=ls, lw=0.8)
        ax.set(xlabel="time since pressure command [ms]", ylabel="speed [rad/s]",
               title=f"{v}, {top:g} MPa: dog indexing (grey) and lock-up (black), chamfer + solid, - dashed")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "chamfer_speeds.png", dpi=110)
    plt.close(fig)

    md = [f"# Dog-chamfer alignment, {p.name}\n\n",
          f"Constant line pressure, solver rtol {opts.rtol:g} / atol {opts.atol:g}{' (quick mode)' if quick else ''}. "
          "Chamfer + / - selects the dog-chamfer face the sleeve meets (the paper's lambda): the index torque "
          "turns the gear one way or the other relative to the hub before the trap. Slip at lock-up = gear P2 "
          "minus hub S2 speed just before full engagement.\n\n",
          report.markdown_table(["variant", "p [MPa]", "chamfer", "engagement [ms]", "dog indexing [ms]",
                                 "slip at lock-up [rad/s]", "lock-up impulse [N m s]", "clonk max [rad/s]",
                                 "2nd-bump ratio"], table),
          "\n## Chamfer - against chamfer +\n\n",
          report.markdown_table(["variant", "p [MPa]", "engagement - minus + [ms]", "abs(slip) + / - [rad/s]",
                                 "clonk ratio -/+", "impulse ratio -/+"],
                                [[d["variant"], f"{d['pressure_mpa']:g}",
                                  f"{d['engagement_ms_minus_vs_plus']:+.3f}",
                                  f"{d['abs_slip_plus']:.2f} / {d['abs_slip_minus']:.2f}",
                                  f"{d['clonk_ratio_minus_over_plus']:.3f}",
                                  f"{d['impulse_ratio_minus_over_plus']:.3f}"]
                                 for d in diffs]),
          "\n![measures](chamfer_alignment.png)\n\n![speeds](chamfer_speeds.png)\n\n"
          "Data: [chamfer_alignment.csv](chamfer_alignment.csv)\n"]
    (out / "chamfer_alignment.md").write_text("".join(md))
    return {"model": p.name, "quick": quick, "options": E.options_dict(opts), "pressures_mpa": list(pressures),
            "variants": list(variants), "cases": entries, "differences": diffs}
