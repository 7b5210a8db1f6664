"""Gear-mesh nonlinearity: how the mesh lash and the mesh damping shape the clonk of the backlash model.

Run: ``dctctrl run mesh_nonlinearity [--quick]``. Backlash variant, constant 10 MPa,
chamfer +. Two one-at-a-time sweeps about the reference model, applied to both
gear meshes (``gear1`` and ``gear2``) together:

1. mesh lash along the line of action ``gear*.lash`` (reference 0.1 mm), nominal damping;
2. mesh damping ``gear*.mesh_c`` as a factor of each mesh's reference value
   (0, 1, 10), nominal lash. The paper's meshes have no damping (factor 0).

The dog-teeth lash of the synchronizers (``sync1.lash``, ``sync2.lash``) is left at
its reference value in both sweeps. Full mode adds an attribution sweep: dog-teeth
lash 0 with the reference mesh lash, and every lash 0 (meshes and dog teeth), to
separate the mesh backlash from the dog-tooth free play. A mesh lash of 0 is
simulated as 0; should it fail, the case is re-run at 1e-6 m and the table says
so. Reported: engagement time, clonk per element and max, 1-3 kHz band energy per
element (and their sum), lock-up impulse. Writes ``mesh_nonlinearity.csv``,
``mesh_nonlinearity.md`` and ``mesh_nonlinearity.png``.

Quick mode: reference, lash 0 and damping 0 only, rtol 1e-6 / atol 1e-8.
Full mode: lash 0, 0.05, 0.1, 0.2 mm, damping x0, x1, x10 and the attribution
sweep, default tolerances.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dctctrl import params, report
from dctctrl import studies as E
from dctctrl.errors import SolverError



VARIANT = "backlash"
PRESSURE_MPA = 10.0
LASH_M = (0.0, 5e-5, 1e-4, 2e-4)
DAMPING_FACTORS = (0.0, 1.0, 10.0)
QUICK_LASH_M = (0.0, 1e-4)
QUICK_DAMPING_FACTORS = (0.0, 1.0)
LASH_FALLBACK_M = 1e-6


def _case_params(p0, lash: float, factor: float, dog_lash: float | None = None):
    values = {"gear1.lash": lash, "gear2.lash": lash,
              "gear1.mesh_c": factor * p0.gear1.mesh_c, "gear2.mesh_c": factor * p0.gear2.mesh_c}
    if dog_lash is not None:
        values.update({"sync1.lash": dog_lash, "sync2.lash": dog_lash})
    return params.replace(p0, values)


def run(out: Path, quick: bool = False) -> dict:
    p0 = params.reference()
    opts = E.QUICK_OPTIONS if quick else E.FULL_OPTIONS
    lashes = QUICK_LASH_M if quick else LASH_M
    factors = QUICK_DAMPING_FACTORS if quick else DAMPING_FACTORS
    lash_ref = p0.gear1.lash
    if p0.gear2.lash != lash_ref:
        E.log(f"mesh_nonlinearity: gear1.lash {lash_ref:g} and gear2.lash {p0.gear2.lash:g} differ; "
              "the sweep sets both to the same value")
    dog_ref = p0.sync2.lash
    # (sweep, mesh lash, damping factor, dog-teeth lash); the reference case is shared by the sweeps
    plan = [("lash", v, 1.0, dog_ref) for v in lashes] + [("damping", lash_ref, f, dog_ref) for f in factors
                                                         if f != 1.0]
    if all(v != lash_ref for v in lashes):
        plan.append(("reference", lash_ref, 1.0, dog_ref))
    if not quick:
        plan += [("attribution", lash_ref, 1.0, 0.0), ("attribution", 0.0, 1.0, 0.0)]
    E.log(f"mesh_nonlinearity: {VARIANT} at {PRESSURE_MPA:g} MPa, {len(plan)} cases, rtol {opts.rtol:g}")
    entries, results = [], {}
    for sweep, lash, fac, dog in plan:
        used, note = lash, ""
        dog_arg = None if dog == dog_ref else dog
        tag = "" if dog == dog_ref else f", dog lash {dog:g} rad"
        try:
            case = E.run_one(_case_params(p0, lash, fac, dog_arg), 1e6 * PRESSURE_MPA, VARIANT, opts,
                             label=f"lash {1e3 * lash:g} mm, mesh_c x{fac:g}{tag}")
        except SolverError as exc:
            if lash != 0.0:
                raise
            E.log(f"  lash 0 failed ({exc}); re-running at {LASH_FALLBACK_M:g} m")
            used, note = LASH_FALLBACK_M, f"lash 0 failed ({str(exc).splitlines()[0]}); run at {LASH_FALLBACK_M:g} m"
            case = E.run_one(_case_params(p0, used, fac, dog_arg), 1e6 * PRESSURE_MPA, VARIANT, opts,
                             label=f"lash {1e3 * used:g} mm, mesh_c x{fac:g}{tag}")
        m = E.measures(case.result)
        e = {"sweep": sweep, "lash_m": used, "lash_requested_m": lash, "mesh_c_factor": fac, "dog_lash_rad": dog,
             "mesh_c_gear1_n_s_m": fac * p0.gear1.mesh_c, "mesh_c_gear2_n_s_m": fac * p0.gear2.mesh_c,
             "reference": bool(lash == lash_ref and fac == 1.0 and dog == dog_ref), "note": note, **m,
             "band_energy_1_3khz_sum": float(np.sum(m["band_energy_1_3khz"])), "wall_s": case.wall_s}
        entries.append(e)
        results[(lash, fac, dog)] = case.result

    header = ["sweep", "lash_m", "mesh_c_factor", "dog_lash_rad", "mesh_c_gear1 [N s/m]",
              "mesh_c_gear2 [N s/m]"] + E.MEASURE_HEADER + ["E_1_3kHz_sum [(rad/s)^2]", "note"]
    rows = [[e["sweep"], f"{e['lash_m']:.3g}", f"{e['mesh_c_factor']:g}", f"{e['dog_lash_rad']:g}",
             f"{e['mesh_c_gear1_n_s_m']:.4g}",
             f"{e['mesh_c_gear2_n_s_m']:.4g}"] + E.measure_row(e) + [f"{e['band_energy_1_3khz_sum']:.5g}", e["note"]]
            for e in entries]
    report.write_csv(out / "mesh_nonlinearity.csv", header, rows)

    def lash_sweep():
        return sorted([e for e in entries if e["mesh_c_factor"] == 1.0 and e["dog_lash_rad"] == dog_ref],
                      key=lambda e: e["lash_m"])

    def damping_sweep():
        return sorted([e for e in entries if e["lash_requested_m"] == lash_ref and e["dog_lash_rad"] == dog_ref],
                      key=lambda e: e["mesh_c_factor"])

    def attribution():
        ref = [e for e in entries if e["reference"]]
        zero = [e for e in entries if e["lash_requested_m"] == 0.0 and e["mesh_c_factor"] == 1.0
                and e["dog_lash_rad"] == dog_ref]
        return ref + zero + [e for e in entries if e["sweep"] == "attribution"]

    # figure
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    ax = axes[0, 0]
    ls = lash_sweep()
    for k in range(4):
        ax.plot([1e3 * e["lash_m"] for e in ls], [e["clonk_elements_rad_s"][k] for e in ls], "o-", label=f"SH{k + 1}")
    ax.set(xlabel="gear-mesh lash [mm] (both meshes)", ylabel="clonk [rad/s]", title="clonk against mesh lash")
    ax2 = ax.twinx()
    ax2.plot([1e3 * e["lash_m"] for e in ls], [e["engagement_time_ms"] for e in ls], "k--", marker="x",
             label="engagement time")
    ax2.set_ylabel("engagement time [ms] (dashed)")
    ax.legend(fontsize=8, loc="lower left")
    ax = axes[0, 1]
    ds = damping_sweep()
    xs = np.arange(len(ds))
    for k in range(4):
        ax.plot(xs, [e["clonk_elements_rad_s"][k] for e in ds], "o-", label=f"SH{k + 1}")
    ax.set_xticks(xs, [f"x{e['mesh_c_factor']:g}" for e in ds])
    ax.set(xlabel="mesh damping factor (both meshes)", ylabel="clonk [rad/s]", title="clonk against mesh damping")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    labels = [f"{1e3 * e['lash_m']:g} mm\nc x{e['mesh_c_factor']:g}"
              + ("" if e["dog_lash_rad"] == dog_ref else f"\ndog {e['dog_lash_rad']:g}") for e in entries]
    width = 0.2
    for k in range(4):
        ax.bar(np.arange(len(entries)) + (k - 1.5) * width, [e["band_energy_1_3khz"][k] for e in entries], width,
               label=f"SH{k + 1}")
    ax.set_xticks(np.arange(len(entries)), labels, fontsize=7)
    ax.set_xlabel("mesh lash, mesh damping factor (, dog-teeth lash [rad] if changed)", fontsize=8)
    ax.set_yscale("log")
    ax.set(ylabel="1-3 kHz band energy [(rad/s)^2]", title="1-3 kHz band energy per element")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    for i, e in enumerate(entries):
        f, a = E.spectra(results[(e["lash_requested_m"], e["mesh_c_factor"], e["dog_lash_rad"])])
        ax.semilogy(f, a[:, 1] + 1e-12, lw=0.7, color=f"C{i}",
                    label=f"lash {1e3 * e['lash_m']:g} mm, c x{e['mesh_c_factor']:g}"
                    + ("" if e["dog_lash_rad"] == dog_ref else f", dog lash {e['dog_lash_rad']:g}"))
    ax.axvspan(*E.CLONK_BAND_HZ, color="orange", alpha=0.12)
    ax.axvspan(*E.BAND_1_3_KHZ, facecolor="none", edgecolor="0.5", hatch="//", lw=0, alpha=0.5)
    ax.set(xlim=(0, 6000), ylim=(1e-6, None), xlabel="frequency [Hz]", ylabel="|SH2 speed| [rad/s]",
           title="element 2 spectrum, 100 ms after lock-up")
    ax.legend(fontsize=7)
    for a_ in axes.flat:
        a_.grid(alpha=0.3)
    fig.suptitle(f"Gear-mesh lash and damping, {p0.name} ({VARIANT}), {PRESSURE_MPA:g} MPa"
                 + (" (quick)" if quick else ""))
    fig.tight_layout()
    fig.savefig(out / "mesh_nonlinearity.png", dpi=110)
    plt.close(fig)

    def md_rows(sel):
        return [[f"{1e3 * e['lash_m']:g}", f"x{e['mesh_c_factor']:g}", f"{e['dog_lash_rad']:g}",
                 f"{e['engagement_time_ms']:.2f}",
                 ", ".join(f"{v:.3g}" for v in e["clonk_elements_rad_s"]), f"{e['clonk_max_rad_s']:.3g}",
                 ", ".join(f"{v:.3g}" for v in e["band_energy_1_3khz"]), f"{e['band_energy_1_3khz_sum']:.3g}",
                 f"{e['lockup_impulse_nms']:.4g}", f"{e['slip_at_lockup_rad_s']:+.2f}"] for e in sel]

    cols = ["mesh lash [mm]", "mesh_c", "dog lash [rad]", "engagement [ms]", "clonk SH1..SH4 [rad/s]", "clonk max",
            "E 1-3 kHz SH1..SH4 [(rad/s)^2]", "E sum", "lock-up impulse [N m s]", "slip at lock-up [rad/s]"]
    notes = [f"* {e['note']}\n" for e in entries if e["note"]]
    md = [f"# Gear-mesh lash and damping, {p0.name} ({VARIANT}, {PRESSURE_MPA:g} MPa, chamfer +)\n\n",
          f"Solver rtol {opts.rtol:g} / atol {opts.atol:g}{' (quick mode)' if quick else ''}. Both gear meshes "
          f"changed together; reference lash {1e3 * lash_ref:g} mm, reference mesh damping "
          f"{p0.gear1.mesh_c:.4g} / {p0.gear2.mesh_c:.4g} N s/m (gear1 / gear2). The dog-teeth lash is unchanged. "
          "The 1-3 kHz band energy is `dctctrl.metrics.band_energy` of the 100 ms post-lock-up spectrum.\n\n",
          "## Mesh lash (nominal damping)\n\n", report.markdown_table(cols, md_rows(lash_sweep())),
          "\n## Mesh damping (nominal lash)\n\n", report.markdown_table(cols, md_rows(damping_sweep())), "\n",
          *(["## Attribution: mesh lash against dog-teeth lash\n\n",
             report.markdown_table(cols, md_rows(attribution())), "\n"] if not quick else []),
          *notes,
          "\n![mesh nonlinearity](mesh_nonlinearity.png)\n\nData: [mesh_nonlinearity.csv](mesh_nonlinearity.csv)\n"]
    (out / "mesh_nonlinearity.md").write_text("".join(md))
    return {"model": p0.name, "variant": VARIANT, "pressure_mpa": PRESSURE_MPA, "quick": quick,
            "options": E.options_dict(opts), "reference_lash_m": lash_ref,
            "reference_mesh_c_n_s_m": [p0.gear1.mesh_c, p0.gear2.mesh_c], "reference_dog_lash_rad": dog_ref,
            "cases": entries}
