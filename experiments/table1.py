"""Paper Table 1: damped free vibration of both model variants against the paper.

Run: ``dctctrl run table1 [--quick]``. Writes ``table1.md``, ``table1_no_backlash.csv``,
``table1_backlash.csv`` and ``table1.png``.

The no-backlash modes are matched to the paper in ascending order (same count).
The backlash model has more elastic modes than the paper lists; each paper mode
is matched to one model mode by the assignment that minimises the total
log-frequency distance (:func:`dctctrl.calibrate.match`), and the unmatched
model modes are listed.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dctctrl import linear, metrics, params, report
from dctctrl.calibrate import match, read_targets

COLUMNS = {"no-backlash": "table1_no_backlash.csv", "backlash": "table1_backlash.csv"}


def compare(p: params.PowertrainParams, variant: str) -> tuple[list[dict], list]:
    """Rows paper-vs-model for one variant, and the model modes left unmatched."""
    _, _, ma = linear.analyse(p, variant)
    targets = read_targets(params.MODELS_DIR / COLUMNS[variant])
    freq = np.array([m.frequency_hz for m in ma.modes])
    order = match(freq, targets)
    rows = []
    for k, (t, j) in enumerate(zip(targets, order)):
        m = ma.modes[j]
        rows.append(dict(mode=k + 1, paper_hz=t.frequency_hz, model_hz=m.frequency_hz,
                         deviation_pct=100 * (m.frequency_hz / t.frequency_hz - 1),
                         paper_zeta_pct=100 * t.damping_ratio, model_zeta_pct=100 * m.damping_ratio,
                         dominant=m.dominant, dominant_inertia=m.dominant_inertia))
    unmatched = [ma.modes[j] for j in sorted(set(range(len(ma.modes))) - set(order))]
    return rows, unmatched


def run(out: Path, quick: bool = False) -> dict:
    p = params.reference()
    summary, md = {"model": p.name}, [f"# Table 1 reproduced: {p.name}\n"]
    fig, ax = plt.subplots(figsize=(7, 6))
    for variant, marker in (("no-backlash", "o"), ("backlash", "s")):
        rows, unmatched = compare(p, variant)
        header = list(rows[0])
        report.write_csv(out / f"table1_{variant.replace('-', '_')}.csv", header,
                         [[f"{v:.4g}" if isinstance(v, float) else v for v in r.values()] for r in rows])
        md.append(f"\n## {variant}\n\n" + report.markdown_table(
            ["mode", "paper f [Hz]", "model f [Hz]", "dev [%]", "paper zeta [%]", "model zeta [%]", "dominant",
             "dominant inertia"],
            [[r["mode"], r["paper_hz"], f"{r['model_hz']:.1f}", f"{r['deviation_pct']:+.2f}",
              f"{r['paper_zeta_pct']:.2f}", f"{r['model_zeta_pct']:.3f}", r["dominant"], r["dominant_inertia"]]
             for r in rows]))
        if unmatched:
            md.append("\nModel modes without a paper counterpart: "
                      + ", ".join(f"{m.frequency_hz:.1f} Hz ({m.dominant})" for m in unmatched) + "\n")
        dev = np.array([abs(r["deviation_pct"]) for r in rows])
        summary[variant] = {"max_abs_deviation_pct": float(dev.max()), "within_2pct": int(np.sum(dev <= 2)),
                            "within_5pct": int(np.sum(dev <= 5)), "modes": len(rows),
                            "unmatched_model_modes_hz": [m.frequency_hz for m in unmatched]}
        ax.loglog([r["paper_hz"] for r in rows], [r["model_hz"] for r in rows], marker, mfc="none",
                  label=f"{variant}: max |dev| {dev.max():.1f}%")
    lim = [3, 7000]
    ax.loglog(lim, lim, "k-", lw=0.8)
    ax.fill_between(lim, [0.95 * v for v in lim], [1.05 * v for v in lim], color="0.85", label="+-5%")
    ax.axvspan(*metrics.CLONK_BAND_HZ, color="orange", alpha=0.1, label="clonk band")
    ax.set(xlabel="paper natural frequency [Hz]", ylabel="model damped natural frequency [Hz]", xlim=lim, ylim=lim,
           title="Table 1: model vs paper")
    ax.grid(which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "table1.png", dpi=110)
    plt.close(fig)
    md.append("\n![model vs paper](table1.png)\n")
    (out / "table1.md").write_text("".join(md))
    return summary
