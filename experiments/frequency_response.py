"""Linearised frequency-response study: how the clonk-band modes move.

Run: ``dctctrl run frequency_response [--quick]``. Two sweeps on the reference model:

1. propshaft element stiffness scaled by a factor (no-backlash model): the
   clonk-band modal frequencies and the synchronizer-torque-to-propshaft
   response;
2. lash contact: the no-backlash model against the backlash model with every
   lash in contact, with the gear-mesh stiffness scaled.

Writes CSV tables, figures and ``frequency_response.md``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dctctrl import linear, metrics, params, report
from dctctrl.powertrain import build

BAND = metrics.CLONK_BAND_HZ


def _band_modes(p, variant):
    _, _, ma = linear.analyse(p, variant)
    return [m for m in ma.modes if BAND[0] <= m.frequency_hz <= BAND[1]]


def _response(p, variant, f_hz, output="omega_SH2"):
    sys_lin = linear.linearize(build(p, variant), p)
    return np.abs(linear.frequency_response(sys_lin, ["T_sync"], [output], f_hz)[(output, "T_sync")])


def run(out: Path, quick: bool = False) -> dict:
    p0 = params.reference()
    f_hz = np.logspace(np.log10(100), np.log10(1e4), 150 if quick else 600)
    factors = [0.5, 1.0, 2.0] if quick else [0.5, 0.75, 1.0, 1.5, 2.0]
    summary = {"model": p0.name, "propshaft_stiffness": [], "mesh_stiffness": []}
    md = [f"# Clonk-band modes under design changes: {p0.name}\n\n## 1. Propshaft element stiffness (no backlash)\n\n"]

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5))
    rows = []
    for fac in factors:
        p = params.replace(p0, {"propshaft.k_element": fac * p0.propshaft.k_element})
        modes = _band_modes(p, "no-backlash")
        for m in modes:
            rows.append([fac, f"{m.frequency_hz:.1f}", f"{100 * m.damping_ratio:.3f}", m.dominant])
        summary["propshaft_stiffness"].append({"factor": fac, "band_modes_hz": [m.frequency_hz for m in modes]})
        ax1.semilogx(f_hz, 20 * np.log10(_response(p, "no-backlash", f_hz)), label=f"k_propshaft x {fac:g}")
    report.write_csv(out / "propshaft_stiffness.csv", ["factor", "frequency_hz", "damping_pct", "dominant"], rows)
    md.append(report.markdown_table(["k factor", "f [Hz]", "zeta [%]", "dominant"], rows))

    md.append("\n## 2. Lash contact and gear-mesh stiffness\n\n")
    rows = []
    nb = _band_modes(p0, "no-backlash")
    rows += [["no-backlash", "-", f"{m.frequency_hz:.1f}", m.dominant] for m in nb]
    ax2.semilogx(f_hz, 20 * np.log10(_response(p0, "no-backlash", f_hz)), "k", label="no backlash")
    for fac in factors:
        p = params.replace(p0, {"gear1.mesh_k": fac * p0.gear1.mesh_k, "gear2.mesh_k": fac * p0.gear2.mesh_k})
        modes = _band_modes(p, "backlash")
        rows += [["backlash, in contact", fac, f"{m.frequency_hz:.1f}", m.dominant] for m in modes]
        summary["mesh_stiffness"].append({"factor": fac, "band_modes_hz": [m.frequency_hz for m in modes]})
        ax2.semilogx(f_hz, 20 * np.log10(_response(p, "backlash", f_hz)), label=f"backlash, mesh k x {fac:g}")
    summary["band_modes"] = {"no-backlash": len(nb), "backlash": len(_band_modes(p0, "backlash"))}
    report.write_csv(out / "lash_contact.csv", ["model", "mesh_k_factor", "frequency_hz", "dominant"], rows)
    md.append(report.markdown_table(["model", "mesh k factor", "f [Hz]", "dominant"], rows))
    md.append(f"\nModes in the clonk band: {summary['band_modes']['no-backlash']} without backlash, "
              f"{summary['band_modes']['backlash']} with every lash in contact.\n\n![response](frequency_response.png)\n")
    for ax, title in ((ax1, "propshaft stiffness"), (ax2, "lash contact / mesh stiffness")):
        ax.axvspan(*BAND, color="orange", alpha=0.12)
        ax.set(xlabel="frequency [Hz]", ylabel="|omega_SH2 / T_sync| [dB re 1 (rad/s)/(N m)]",
               title=f"synchronizer torque to propshaft element 2: {title}")
        ax.grid(which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "frequency_response.png", dpi=110)
    plt.close(fig)
    (out / "frequency_response.md").write_text("".join(md))
    return summary
