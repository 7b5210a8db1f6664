"""Paper Figs. 2 and 4: engagements of the no-backlash model at 1-5 and 10 MPa.

Run: ``dctctrl run fig2_fig4 [--quick]``. Constant line pressure, chamfer
alignment +, the reference model. Writes

* ``fig2_speeds.png`` -- sleeve/hub and gear speeds against time, one panel per pressure (Fig. 2);
* ``fig4_spectra.png`` -- amplitude spectra of the 4 propshaft element speeds over the
  100 ms after lock-up, one panel per element, one line per pressure (Fig. 4);
* ``fig2_fig4.csv`` -- engagement time, clonk per element and max, lock-up impulse,
  second-bump ratio, 1-3 kHz band energy, spectral peaks and stage durations per pressure;
* ``fig2_fig4.md`` -- the table and the comparison with the paper's section 4.1.

Quick mode: 2 and 10 MPa at rtol 1e-6 / atol 1e-8. Full mode: the simulator's
default tolerances (rtol 1e-8 / atol 1e-10).
"""

from __future__ import annotations

from pathlib import Path

from dctctrl import params, report
from dctctrl import studies as E



VARIANT = "no-backlash"
PRESSURES_MPA = (1, 2, 3, 4, 5, 10)
QUICK_PRESSURES_MPA = (2, 10)
#: Paper section 4.1: (pressure MPa, relation, engagement time ms).
PAPER_MS = {1: (">", 120.0), 2: ("~", 60.0), 10: ("~", 20.0)}
#: "about" is taken as within this relative deviation.
ABOUT_TOL = 0.15


def brief_fit_ms(p_mpa: float) -> float:
    """The brief's reading of section 4.1: a fixed 9 ms plus a cone time proportional to 1/p."""
    return 9.0 + 111.0 / p_mpa


def paper_check(p_mpa: float, t_ms: float) -> dict | None:
    if p_mpa not in PAPER_MS:
        return None
    rel, ref = PAPER_MS[p_mpa]
    if rel == ">":
        ok = t_ms > ref
        text = f"> {ref:g} ms"
    else:
        ok = abs(t_ms / ref - 1) <= ABOUT_TOL
        text = f"about {ref:g} ms"
    return {"paper": text, "paper_ms": ref, "deviation_pct": 100 * (t_ms / ref - 1), "consistent": bool(ok)}


def run(out: Path, quick: bool = False) -> dict:
    p = params.reference()
    opts = E.QUICK_OPTIONS if quick else E.FULL_OPTIONS
    pressures = QUICK_PRESSURES_MPA if quick else PRESSURES_MPA
    E.log(f"fig2_fig4: {VARIANT}, {', '.join(f'{v:g}' for v in pressures)} MPa, rtol {opts.rtol:g}")
    cases = [E.run_one(p, 1e6 * mpa, VARIANT, opts, +1, label=f"{mpa:g} MPa") for mpa in pressures]

    rows, table, entries = [], [], []
    for mpa, c in zip(pressures, cases):
        m = E.measures(c.result)
        chk = paper_check(mpa, m["engagement_time_ms"])
        entries.append({"pressure_mpa": mpa, **m, "brief_fit_ms": brief_fit_ms(mpa), "paper": chk,
                        "wall_s": c.wall_s})
        rows.append([f"{mpa:g}"] + E.measure_row(m))
        table.append([f"{mpa:g}", f"{m['engagement_time_ms']:.2f}", chk["paper"] if chk else "-",
                      f"{brief_fit_ms(mpa):.1f}",
                      ", ".join(f"{v:.3g}" for v in m["clonk_elements_rad_s"]), f"{m['clonk_max_rad_s']:.3g}",
                      f"{m['lockup_impulse_nms']:.4g}", f"{m['slip_at_lockup_rad_s']:+.2f}",
                      E.fmt(m["second_bump_ratio"], ".3f")])
    report.write_csv(out / "fig2_fig4.csv", ["pressure_mpa"] + E.MEASURE_HEADER, rows)

    E.plot_speeds(cases, out / "fig2_speeds.png",
                  f"Fig. 2: sleeve/hub and gear speeds, {p.name} ({VARIANT}), constant line pressure, chamfer +",
                  ncols=3 if len(cases) > 4 else 2)
    colors = E.pressure_colors(pressures)
    E.plot_spectra([(f"{mpa:g} MPa", c.result, {"color": colors[mpa]}) for mpa, c in zip(pressures, cases)],
                   out / "fig4_spectra.png",
                   f"Fig. 4: propshaft element speed spectra, 100 ms after lock-up, {p.name} ({VARIANT})")

    stage_rows = [[f"{mpa:g}"] + [f"{e['stage_ms'][n]:.2f}" for n in E.TIMED_STAGES]
                  for mpa, e in zip(pressures, entries)]
    checks = [(mpa, e["paper"]) for mpa, e in zip(pressures, entries) if e["paper"]]
    md = [f"# Paper Figs. 2 and 4: engagement without backlash, {p.name}\n\n",
          f"Constant line pressure from t = 0, chamfer alignment +, solver rtol {opts.rtol:g} / atol {opts.atol:g}"
          f"{' (quick mode)' if quick else ''}. Engagement time from the pressure command to full engagement; "
          "clonk = RMS of the 300-5000 Hz zero-phase band-passed, rigid-body-free propshaft element speed over "
          "the 100 ms after lock-up (`Result.clonk`).\n\n",
          report.markdown_table(["p [MPa]", "engagement [ms]", "paper §4.1", "brief fit 9+111/p [ms]",
                                 "clonk SH1..SH4 [rad/s]", "clonk max", "lock-up impulse [N m s]",
                                 "slip at lock-up [rad/s]", "2nd-bump ratio"], table),
          "\n## Comparison with the paper (§4.1)\n\n"]
    for mpa, chk in checks:
        e = next(x for x in entries if x["pressure_mpa"] == mpa)
        md.append(f"* {mpa:g} MPa: model {e['engagement_time_ms']:.1f} ms, paper {chk['paper']} "
                  f"({chk['deviation_pct']:+.1f} %): {'consistent' if chk['consistent'] else 'NOT consistent'}"
                  f"{'' if chk['paper'].startswith('>') else f' (about = within {100 * ABOUT_TOL:g} %)'}\n")
    if len(entries) >= 2:
        hi, lo = entries[-1], entries[0]
        md.append(f"\nClonk max grows from {lo['clonk_max_rad_s']:.3g} rad/s at {lo['pressure_mpa']:g} MPa to "
                  f"{hi['clonk_max_rad_s']:.3g} rad/s at {hi['pressure_mpa']:g} MPa; lock-up impulse from "
                  f"{lo['lockup_impulse_nms']:.3g} to {hi['lockup_impulse_nms']:.3g} N m s (paper: the impulse "
                  "and the post-engagement response grow with the line pressure).\n")
    md += ["\n## Stage durations [ms]\n\n",
           report.markdown_table(["p [MPa]"] + list(E.TIMED_STAGES), stage_rows),
           "\n![Fig. 2](fig2_speeds.png)\n\n![Fig. 4](fig4_spectra.png)\n\nData: [fig2_fig4.csv](fig2_fig4.csv)\n"]
    (out / "fig2_fig4.md").write_text("".join(md))
    return {"model": p.name, "variant": VARIANT, "quick": quick, "options": E.options_dict(opts),
            "pressures_mpa": list(pressures), "cases": entries,
            "paper_consistent": all(chk["consistent"] for _, chk in checks)}
