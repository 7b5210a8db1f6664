"""Results on disk: atomic result folders, CSV/JSON tables and report figures."""

from __future__ import annotations

import csv
import json
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dctctrl.linear import CLONK_BAND_HZ, ModalAnalysis  # noqa: E402


@contextmanager
def results_folder(path: str | Path):
    """Write a results folder atomically.

    Yields a temporary sibling folder; on success it replaces ``path`` in one
    rename, on any exception it is removed, so a failed or interrupted run
    never leaves a half-written folder behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if path.exists():
        shutil.rmtree(path)
    tmp.rename(path)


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


def plot_mode_shapes(ma: ModalAnalysis, body_order: list[str], path: Path, translational=()) -> None:
    """One bar chart per elastic mode: real mode-shape amplitude of every body.

    Angles are referred to the wheel; bearing displacements (green) are shown
    as the equivalent angle of the gear they carry, referred the same way.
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
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_bode(resp: dict, inputs: list[str], outputs: list[str], path: Path, title: str) -> None:
    """Magnitude and phase from each input (column) to each output, clonk band shaded."""
    f = resp["f_hz"]
    fig, axes = plt.subplots(2, len(inputs), figsize=(6.5 * len(inputs), 7), sharex=True, squeeze=False)
    for j, inp in enumerate(inputs):
        mag_ax, ph_ax = axes[0, j], axes[1, j]
        for o in outputs:
            h = resp[(o, inp)]
            mag_ax.semilogx(f, 20 * np.log10(np.abs(h) + 1e-300), label=o)
            ph_ax.semilogx(f, np.degrees(np.unwrap(np.angle(h))), label=o)
        for ax in (mag_ax, ph_ax):
            ax.axvspan(*CLONK_BAND_HZ, color="orange", alpha=0.12, label="clonk band 300-5000 Hz")
            ax.grid(which="both", alpha=0.3)
        mag_ax.set_title(f"from {inp} [N m]")
        mag_ax.set_ylabel("magnitude [dB re 1 (rad/s)/(N m)]")
        ph_ax.set_ylabel("phase [deg]")
        ph_ax.set_xlabel("frequency [Hz]")
        ph_ax.set_xlim(f[0], f[-1])
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def bode_rows(resp: dict, inputs: list[str], outputs: list[str]):
    """CSV header and rows: magnitude and phase of every input/output pair per frequency."""
    header = ["f_hz"]
    cols = []
    for inp in inputs:
        for o in outputs:
            header += [f"mag_{o}_per_{inp} [(rad/s)/(N m)]", f"phase_{o}_per_{inp} [deg]"]
            h = resp[(o, inp)]
            cols += [np.abs(h), np.degrees(np.unwrap(np.angle(h)))]
    rows = np.column_stack([resp["f_hz"], *cols])
    return header, [[f"{v:.8g}" for v in row] for row in rows]
