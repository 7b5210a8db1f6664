"""Regenerate the modal regression CSVs after a deliberate change of the reference model.

Run from the repository root: ``python tests/data/make_modes_regression.py``.
"""

from pathlib import Path

from dctctrl import linear, params

HERE = Path(__file__).parent

if __name__ == "__main__":
    p = params.reference()
    for variant in ("no-backlash", "backlash"):
        _, _, ma = linear.analyse(p, variant)
        rows = ["# regression of the reference model's elastic modes; tolerances per row",
                "frequency_hz,damping_ratio,dominant,frequency_rtol,damping_atol"]
        rows += [f"{m.frequency_hz:.6f},{m.damping_ratio:.6e},{m.dominant},1e-4,1e-5" for m in ma.modes]
        (HERE / f"modes_reference_{variant.replace('-', '_')}.csv").write_text("\n".join(rows) + "\n")
