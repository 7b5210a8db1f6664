"""Paper Figs. 3 and 5: engagements of the backlash model, and its 1-3 kHz content.

Run: ``dctctrl run fig3_fig5 [--quick]``. Constant line pressure, chamfer
alignment +, the reference model. Writes

* ``fig3_speeds.png`` -- sleeve/hub and gear speeds, one panel per pressure (Fig. 3);
* ``fig5_spectra.png`` -- amplitude spectra of the 4 propshaft element speeds over the
  100 ms after lock-up, one panel per element, one line per pressure (Fig. 5);
* ``variants_spectra.png`` -- backlash against no-backlash spectra at the comparison
  pressures, and ``band_energy.png`` -- their 1-3 kHz band energy per element;
* ``fig3_fig5.csv`` (backlash table, same columns as ``fig2_fig4.csv``),
  ``band_energy_1_3khz.csv`` and ``fig3_fig5.md``.

The paper's conclusion under test: the backlash model carries more energy between
1 and 3 kHz than the no-backlash model, particularly at 5 and 10 MPa. Band energy is
:func:`dctctrl.metrics.band_energy` (sum of squared amplitudes of the Hann-windowed
spectrum), a relative measure: both variants use the same window, rate and FFT length.

Quick mode: 10 MPa only, both variants, rtol 1e-6 / atol 1e-8. Full mode:
backlash at 1, 2, 5, 10 MPa and no-backlash at 5 and 10 MPa, default tolerances.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dctctrl import params, report
from dctctrl import studies as E



PRESSURES_MPA = (1, 2, 5, 10)
COMPARE_MPA = (5, 10)
QUICK_PRESSURES_MPA = (10,)
QUICK_COMPARE_MPA = (10,)


def run(out: Path, quick: bool = False) -> dict:
    p = params.reference()
    opts = E.QUICK_OPTIONS if quick else E.FULL_OPTIONS
    pressures = QUICK_PRESSURES_MPA if quick else PRESSURES_MPA
    compare = QUICK_COMPARE_MPA if quick else COMPARE_MPA
    E.log(f"fig3_fig5: backlash at {', '.join(f'{v:g}' for v in pressures)} MPa, no-backlash at "
          f"{', '.join(f'{v:g}' for v in compare)} MPa, rtol {opts.rtol:g}")
    bl = {mpa: E.run_one(p, 1e6 * mpa, "backlash", opts, +1, label=f"backlash {mpa:g} MPa") for mpa in pressures}
    nb = {mpa: E.run_one(p, 1e6 * mpa, "no-backlash", opts, +1, label=f"no-backlash {mpa:g} MPa")
          for mpa in compare}

    # ---- Fig. 3 / Fig. 5 table (backlash)
    rows, table, entries = [], [], []
    for mpa in pressures:
        m = E.measures(bl[mpa].result)
        entries.append({"pressure_mpa": mpa, **m, "wall_s": bl[mpa].wall_s})
        rows.append([f"{mpa:g}"] + E.measure_row(m))
        table.append([f"{mpa:g}", f"{m['engagement_time_ms']:.2f}",
                      ", ".join(f"{v:.3g}" for v in m["clonk_elements_rad_s"]), f"{m['clonk_max_rad_s']:.3g}",
                      f"{m['lockup_impulse_nms']:.4g}", f"{m['slip_at_lockup_rad_s']:+.2f}",
                      E.fmt(m["second_bump_ratio"], ".3f"), ", ".join(f"{v:.0f}" for v in m["peak_hz"])])
    report.write_csv(out / "fig3_fig5.csv", ["pressure_mpa"] + E.MEASURE_HEADER, rows)
    E.plot_speeds([bl[mpa] for mpa in pressures], out / "fig3_speeds.png",
                  f"Fig. 3: sleeve/hub and gear speeds, {p.name} (backlash), constant line pressure, chamfer +")
    colors = E.pressure_colors(pressures)
    E.plot_spectra([(f"{mpa:g} MPa", bl[mpa].result, {"color": colors[mpa]}) for mpa in pressures],
                   out / "fig5_spectra.png",
                   f"Fig. 5: propshaft element speed spectra, 100 ms after lock-up, {p.name} (backlash)",
                   extra_band=E.BAND_1_3_KHZ)

    # ---- 1-3 kHz band energy, backlash vs no-backlash
    band_rows, comparison, nb_entries = [], [], []
    for mpa in compare:
        mb, mn = E.measures(bl[mpa].result), E.measures(nb[mpa].result)
        nb_entries.append({"pressure_mpa": mpa, **mn, "wall_s": nb[mpa].wall_s})
        eb, en = np.array(mb["band_energy_1_3khz"]), np.array(mn["band_energy_1_3khz"])
        ratio = eb / np.maximum(en, 1e-300)
        for k in range(len(eb)):
            band_rows.append([f"{mpa:g}", f"SH{k + 1}", f"{eb[k]:.5g}", f"{en[k]:.5g}", f"{ratio[k]:.4g}",
                              "yes" if eb[k] > en[k] else "no"])
        band_rows.append([f"{mpa:g}", "sum", f"{eb.sum():.5g}", f"{en.sum():.5g}", f"{eb.sum() / en.sum():.4g}",
                          "yes" if eb.sum() > en.sum() else "no"])
        comparison.append({
            "pressure_mpa": mpa, "backlash": [float(v) for v in eb], "no_backlash": [float(v) for v in en],
            "ratio": [float(v) for v in ratio], "ratio_sum": float(eb.sum() / en.sum()),
            "backlash_more_every_element": bool(np.all(eb > en)), "backlash_more_in_sum": bool(eb.sum() > en.sum()),
            "clonk_max_backlash_rad_s": mb["clonk_max_rad_s"], "clonk_max_no_backlash_rad_s": mn["clonk_max_rad_s"],
            "engagement_ms_backlash": mb["engagement_time_ms"], "engagement_ms_no_backlash": mn["engagement_time_ms"],
        })
    report.write_csv(out / "band_energy_1_3khz.csv",
                     ["pressure_mpa", "element", "E_backlash [(rad/s)^2]", "E_no_backlash [(rad/s)^2]", "ratio",
                      "backlash_more"], band_rows)

    series = []
    for mpa in compare:
        series.append((f"backlash {mpa:g} MPa", bl[mpa].result, {"color": colors.get(mpa, "C3")}))
        series.append((f"no-backlash {mpa:g} MPa", nb[mpa].result, {"color": colors.get(mpa, "C3"), "ls": "--",
                                                                    "alpha": 0.8}))
    E.plot_spectra(series, out / "variants_spectra.png",
                   f"Backlash (solid) against no-backlash (dashed), 100 ms after lock-up, {p.name}",
                   extra_band=E.BAND_1_3_KHZ)

    fig, ax = plt.subplots(figsize=(8, 4.5))
    x = np.arange(4)
    w = 0.8 / (2 * len(compare))
    for i, c in enumerate(comparison):
        ax.bar(x + (2 * i) * w, c["backlash"], w, label=f"backlash {c['pressure_mpa']:g} MPa", color=f"C{2 * i}")
        ax.bar(x + (2 * i + 1) * w, c["no_backlash"], w, label=f"no-backlash {c['pressure_mpa']:g} MPa",
               color=f"C{2 * i + 1}")
    ax.set_yscale("log")
    ax.set_xticks(x + w * (2 * len(compare) - 1) / 2, [f"SH{k + 1}" for k in range(4)])
    ax.set(ylabel="1-3 kHz band energy, sum A_k^2 [(rad/s)^2]",
           title=f"1-3 kHz content of the propshaft element speeds after lock-up, {p.name}")
    ax.grid(axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "band_energy.png", dpi=110)
    plt.close(fig)

    # ---- Markdown
    md = [f"# Paper Figs. 3 and 5: engagement with backlash, {p.name}\n\n",
          f"Constant line pressure from t = 0, chamfer alignment +, solver rtol {opts.rtol:g} / atol {opts.atol:g}"
          f"{' (quick mode)' if quick else ''}. Lock-up impulse with backlash: the largest |integral of the "
          "dog-teeth torque| within 5 ms of the trap (`Result.lockup_impulse_nms`), not the plastic-impact "
          "impulse of the no-backlash model, so the two columns are not directly comparable.\n\n",
          report.markdown_table(["p [MPa]", "engagement [ms]", "clonk SH1..SH4 [rad/s]", "clonk max",
                                 "lock-up impulse [N m s]", "slip at lock-up [rad/s]", "2nd-bump ratio",
                                 "in-band peak SH1..SH4 [Hz]"], table),
          "\n## Stage durations [ms]\n\n",
          report.markdown_table(["p [MPa]"] + list(E.TIMED_STAGES),
                                [[f"{e['pressure_mpa']:g}"] + [f"{e['stage_ms'][n]:.2f}" for n in E.TIMED_STAGES]
                                 for e in entries]),
          "\n## 1-3 kHz band energy: backlash against no-backlash\n\n",
          "Paper (§5, conclusions): the backlash model excites a broad range of frequencies between 1000 and "
          "3000 Hz, particularly at 5 and 10 MPa.\n\n",
          report.markdown_table(["p [MPa]", "element", "E backlash", "E no-backlash", "ratio", "backlash more?"],
                                band_rows), "\n"]
    for c in comparison:
        verdict = ("holds for every element" if c["backlash_more_every_element"] else
                   "holds in the sum over elements but not for every element" if c["backlash_more_in_sum"] else
                   "does NOT hold")
        md.append(f"* {c['pressure_mpa']:g} MPa: 1-3 kHz energy ratio backlash/no-backlash "
                  + ", ".join(f"{v:.3g}" for v in c["ratio"]) + f" (sum {c['ratio_sum']:.3g}): the paper's "
                  f"conclusion {verdict}. Clonk max {c['clonk_max_backlash_rad_s']:.3g} vs "
                  f"{c['clonk_max_no_backlash_rad_s']:.3g} rad/s; engagement {c['engagement_ms_backlash']:.2f} vs "
                  f"{c['engagement_ms_no_backlash']:.2f} ms.\n")
    md.append("\n![Fig. 3](fig3_speeds.png)\n\n![Fig. 5](fig5_spectra.png)\n\n![variants](variants_spectra.png)\n\n"
              "![band energy](band_energy.png)\n\nData: [fig3_fig5.csv](fig3_fig5.csv), "
              "[band_energy_1_3khz.csv](band_energy_1_3khz.csv)\n")
    (out / "fig3_fig5.md").write_text("".join(md))
    return {"model": p.name, "quick": quick, "options": E.options_dict(opts), "pressures_mpa": list(pressures),
            "backlash": entries, "no_backlash": nb_entries, "band_1_3khz": comparison,
            "backlash_more_1_3khz_energy": all(c["backlash_more_in_sum"] for c in comparison)}
