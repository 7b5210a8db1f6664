"""The notebooks of ``examples/`` run from top to bottom and draw their figures.

Each notebook is a jupytext percent script, executed cell by cell in a fresh Python
kernel by nbclient, as Jupyter would run it: a cell that raises fails the test.
"""

import os
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
NOTEBOOKS = sorted(EXAMPLES.glob("*.py"))


def test_the_three_workflows_have_a_notebook():
    assert [p.stem for p in NOTEBOOKS] == ["frequency_response", "open_loop_vs_shaped", "optimize_profile"]


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path, monkeypatch):
    jupytext = pytest.importorskip("jupytext", reason="the test extra installs jupytext")
    from nbclient import NotebookClient

    # the kernel ("python3", installed by ipykernel) starts `python` from PATH: this interpreter's
    monkeypatch.setenv("PATH", os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend shows the figures
    nb = jupytext.read(path)
    assert nb.cells[0].cell_type == "markdown" and "Quick settings" in nb.cells[0].source
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    figures = sum("image/png" in o.get("data", {}) for c in code for o in c.outputs)
    assert figures >= 2, f"{path.name}: {figures} figures"
    assert not [o for c in code for o in c.outputs if o.output_type == "error"]
