"""Results on disk: atomic result folders, CSV/JSON tables and report figures.

Importing this module leaves matplotlib's backend alone; the command line selects Agg.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dctctrl.linear import ModalAnalysis
from dctctrl.metrics import CLONK_BAND_HZ
from dctctrl.outdir import results_folder  # noqa: F401 - report.results_folder, as the commands use it


def finish(fig, path: Path | None = None, dpi: int = 110):
    """Save a report figure to ``path`` and close it, or hand it back when ``path`` is None.

    Every ``plot_*`` function of dctctrl ends here: a command writes PNG files, a
    notebook or script gets the :class:`matplotlib.figure.Figure` to show or save itself.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : Path, optional
        File to write (its suffix picks the format: PNG, SVG, PDF).
    dpi : int
        Resolution of a raster file [dots per inch].

    Returns
    -------
    matplotlib.figure.Figure or None
        ``fig`` when ``path`` is None, else None (the figure is closed).
    """
    if path is None:
        return fig
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return None


def write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")


def write_csv(path: Path, header: list[str], rows) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


def markdown_table(header: list[str], rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


MODE_HEADER = ["mode", "frequency_hz", "damping_ratio_pct", "dominant", "dominant_inertia"]


def mode_rows(ma: ModalAnalysis) -> list[list]:
    return [[k + 1, f"{m.frequency_hz:.1f}", f"{100 * m.damping_ratio:.3f}", m.dominant, m.dominant_inertia]
            for k, m in enumerate(ma.modes)]


def plot_mode_shapes(ma: ModalAnalysis, body_order: list[str], path: Path | None = None, translational=()):
    """One bar chart per elastic mode: real mode-shape amplitude of every body.

    Angles are referred to the wheel; bearing displacements (green) are shown
    as the equivalent angle of the gear they carry, referred the same way. Written
    to ``path``, or returned as a figure when ``path`` is None (:func:`finish`).
    """
    n = len(ma.modes)
    cols = 3
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(15, 2.2 * rows), sharex=True, squeeze=False)
    x = np.arange(len(body_order))
    for k, ax in enumerate(axes.flat):
        if k >= n:
            ax.axis("off")
            continue
        m = ma.modes[k]
        amp = [m.shape[b] for b in body_order]
        colors = ["C3" if b == m.dominant_inertia else ("C2" if b in translational else "C0") for b in body_order]
        ax.bar(x, amp, color=colors)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylim(-1.1, 1.1)
        ax.set_title(f"{k + 1}: {m.frequency_hz:.1f} Hz, zeta {100 * m.damping_ratio:.2f}% - {m.dominant}",
                     fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    for ax in axes[-1]:
        ax.set_xticks(x, body_order, rotation=90, fontsize=7)
    fig.suptitle(f"Mode shapes, {ma.model} ({ma.variant}): angles referred to the wheel, max 1; "
                 "largest kinetic energy red, bearing displacements green (as gear angle)")
    fig.tight_layout()
    return finish(fig, path)


def speed_per(unit: str) -> str:
    """The unit of a speed response to an input in ``unit``: ``(rad/s)/(N m)``, ``(rad/s)/Pa``."""
    return f"(rad/s)/({unit})" if " " in unit else f"(rad/s)/{unit}"


def plot_bode(resp: dict, inputs: list[str], outputs: list[str], path: Path | None, title: str,
              units: dict | None = None):
    """Magnitude and phase from each input (column) to each output, clonk band shaded.

    ``units`` maps an input to its unit (default ``"N m"``, a torque); the outputs are
    speeds [rad/s]. Written to ``path``, or returned as a figure when ``path`` is None.
    """
    units = units or {}
    f = resp["f_hz"]
    fig, axes = plt.subplots(2, len(inputs), figsize=(6.5 * len(inputs), 7), sharex=True, squeeze=False)
    for j, inp in enumerate(inputs):
        unit = units.get(inp, "N m")
        mag_ax, ph_ax = axes[0, j], axes[1, j]
        for o in outputs:
            h = resp[(o, inp)]
            mag_ax.semilogx(f, 20 * np.log10(np.abs(h) + 1e-300), label=o)
            ph_ax.semilogx(f, np.degrees(np.unwrap(np.angle(h))), label=o)
        for ax in (mag_ax, ph_ax):
            ax.axvspan(*CLONK_BAND_HZ, color="orange", alpha=0.12, label="clonk band 300-5000 Hz")
            ax.grid(which="both", alpha=0.3)
        mag_ax.set_title(f"from {inp} [{unit}]")
        mag_ax.set_ylabel(f"magnitude [dB re 1 {speed_per(unit)}]")
        ph_ax.set_ylabel("phase [deg]")
        ph_ax.set_xlabel("frequency [Hz]")
        ph_ax.set_xlim(f[0], f[-1])
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return finish(fig, path)


def bode_rows(resp: dict, inputs: list[str], outputs: list[str], units: dict | None = None):
    """CSV header and rows: magnitude and phase of every input/output pair per frequency.

    ``units`` maps an input to its unit (default ``"N m"``).
    """
    units = units or {}
    header = ["f_hz"]
    cols = []
    for inp in inputs:
        unit = units.get(inp, "N m")
        for o in outputs:
            header += [f"mag_{o}_per_{inp} [{speed_per(unit)}]", f"phase_{o}_per_{inp} [deg]"]
            h = resp[(o, inp)]
            cols += [np.abs(h), np.degrees(np.unwrap(np.angle(h)))]
    rows = np.column_stack([resp["f_hz"], *cols])
    return header, [[f"{v:.8g}" for v in row] for row in rows]


STAGE_COLORS = {"free_fly_1": "0.92", "cone_wiping": "#fde0c5", "blocking": "#f9c89b", "cone_lock": "k",
                "ring_unblocking": "#c6dbef", "free_fly_2": "0.85", "dog_indexing": "#c7e9c0", "engaged": "white"}


def _shade_stages(ax, stages, label=False):
    seen = set()  # a stage the run enters again is shaded again but named once in the legend
    for s in stages:
        if s["end_s"] > s["start_s"] and s["name"] != "engaged":
            ax.axvspan(1e3 * s["start_s"], 1e3 * s["end_s"], color=STAGE_COLORS.get(s["name"], "0.9"), alpha=0.8,
                       lw=0, label=s["name"] if label and s["name"] not in seen else None)
            seen.add(s["name"])


def plot_engagement(res, path: Path | None = None):
    """Sleeve/hub and gear speeds (paper's Figs. 2/3), sleeve travel, forces, pressures; stages shaded.

    Written to ``path``, or returned as a figure when ``path`` is None (:func:`finish`).
    """
    t = 1e3 * res.t
    sig = res.signals
    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    ax = axes[0]
    _shade_stages(ax, res.stages, label=True)
    ax.plot(t, sig["omega_S2"], label="sleeve / hub S2")
    ax.plot(t, sig["omega_P2"], label="gear P2")
    ax.plot(t, sig["omega_R2"], "--", lw=0.8, label="blocker ring")
    ax.set_ylabel("speed [rad/s]")
    ax.legend(fontsize=7, ncol=4, loc="upper right")
    ax.set_title(f"{res.model} ({res.variant}), {res.profile.describe()}, chamfer {'+' if res.chamfer > 0 else '-'}: "
                 f"engagement {1e3 * res.engagement_time_s:.1f} ms")
    ax = axes[1]
    _shade_stages(ax, res.stages)
    ax.plot(t, 1e3 * sig["x_sleeve"], "k")
    ax.set_ylabel("sleeve travel [mm]")
    ax = axes[2]
    _shade_stages(ax, res.stages)
    ax.plot(t, sig["F_piston"], label="piston pressure force")
    ax.plot(t, sig["F_axial"], label="sleeve axial force on chamfers")
    ax.set_ylabel("force [N]")
    ax.legend(fontsize=7)
    ax = axes[3]
    _shade_stages(ax, res.stages)
    ax.plot(t, 1e-6 * sig["p_L"], "k--", label="line p_L")
    ax.plot(t, 1e-6 * sig["p_A"], label="apply chamber p_A")
    ax.plot(t, 1e-6 * sig["p_B"], label="release chamber p_B")
    ax.set_ylabel("pressure [MPa]")
    ax.set_xlabel("time since pressure command [ms]")
    ax.legend(fontsize=7)
    for a in axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    return finish(fig, path)


def plot_spectra(res, path: Path | None = None):
    """Amplitude spectra of the propshaft element speeds after lock-up (paper's Figs. 4/5).

    Written to ``path``, or returned as a figure when ``path`` is None (:func:`finish`).
    """
    from dctctrl import metrics

    fig, axes = plt.subplots(len(res.propshaft), 1, figsize=(9, 2.3 * len(res.propshaft)), sharex=True)
    t0 = res.lockup["t_s"]
    for ax, b in zip(np.atleast_1d(axes), res.propshaft):
        y = res.signals[f"omega_{b}"] - res.signals["omega_T"] * res.rigid_ratios[b]
        f, a = metrics.amplitude_spectrum(res.t, y, t0, metrics.CLONK_WINDOW_S)
        ax.semilogy(f, a + 1e-12)
        ax.axvspan(*CLONK_BAND_HZ, color="orange", alpha=0.12)
        ax.set_ylabel(f"|{b}| [rad/s]")
        ax.grid(which="both", alpha=0.3)
        ax.set_xlim(0, 6000)
    np.atleast_1d(axes)[-1].set_xlabel("frequency [Hz]")
    np.atleast_1d(axes)[0].set_title(f"Propshaft element speed spectra, 100 ms after lock-up: {res.model} "
                                     f"({res.variant}), {res.profile.describe()}")
    fig.tight_layout()
    return finish(fig, path)


def save_trajectories(res, folder: Path, formats=("npz",)) -> list[str]:
    """Write the named signals: NPZ always, CSV and/or MAT on request. Returns the file names."""
    names = ["t", *res.signals]
    data = {"t": res.t, **res.signals}
    units = {"t": "s", **res.units}
    files = ["trajectories.npz"]
    np.savez_compressed(folder / "trajectories.npz", **data, units=json.dumps(units))
    if "csv" in formats:
        header = [f"{n} [{units[n]}]" for n in names]
        write_csv(folder / "trajectories.csv", header, np.column_stack([data[n] for n in names]).tolist())
        files.append("trajectories.csv")
    if "mat" in formats:
        import scipy.io

        scipy.io.savemat(folder / "trajectories.mat", {**{n.replace(".", "_"): data[n] for n in names},
                                                        "units": json.dumps(units)})
        files.append("trajectories.mat")
    return files


def engagement_report(res, summary: dict, files: list[str]) -> str:
    rows = [[s["name"], f"{1e3 * s['start_s']:.3f}", f"{1e3 * s['end_s']:.3f}",
             f"{1e3 * (s['end_s'] - s['start_s']):.3f}"] for s in summary["stages"]]
    c = summary["clonk"]
    sbr = summary["second_bump_ratio"]
    nb = summary.get("neighbours")
    if nb:
        st = nb["clonk_max_rad_s"]
        horizon = ("never reaches 5 % of the clonk" if nb["horizon_ms"] is None
                   else f"reaches 5 % of the clonk {nb['horizon_ms']:.1f} ms after lock-up")
        spread_line = (f"* clonk max over {nb['n']} runs with the line pressure scaled by "
                       f"1 + k {nb['pressure_step_rel']:g}: mean {st['mean']:.4g} rad/s, standard deviation "
                       f"{st['std']:.2g}, standard error {st['sem']:.2g}; the separation of the first two {horizon}\n")
    elif res.variant == "backlash":
        spread_line = ("* with backlash the rattle after lock-up is chaotic and one run's clonk is one sample of its "
                       "spread (docs/simulation.md, section 12.1): rerun with `--neighbours N` for its mean\n")
    else:
        spread_line = ""
    return (f"# Synchronizer engagement: {res.model} ({res.variant})\n\n"
            f"Profile: {res.profile.describe()}; chamfer alignment {summary['chamfer']}.\n\n"
            f"* engagement time: **{1e3 * summary['engagement_time_s']:.2f} ms**\n"
            f"* lock-up impulse: {summary['lockup_impulse_nms']:.4g} N m s\n"
            + (f"* second-bump ratio: {sbr:.3f} (industry target <= 1/3)\n" if sbr is not None else
               "* second-bump ratio: - (no blocking stage)\n")
            + "* clonk (RMS 300-5000 Hz, 100 ms after lock-up) per element [rad/s]: "
            + ", ".join(f"{v:.4g}" for v in c["elements_rad_s"]) + f"; max {c['max_rad_s']:.4g}\n"
            + spread_line
            + f"* energy audit residual: {100 * summary['energy_audit']['residual_rel']:.2e} % of the work in\n\n"
            + markdown_table(["stage", "start [ms]", "end [ms]", "duration [ms]"], rows)
            + "\n![engagement](engagement.png)\n\n![spectra](spectra.png)\n\n"
            + "Data: " + ", ".join(f"[{f}]({f})" for f in files) + "\n")
