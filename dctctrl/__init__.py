"""dctctrl: synchronizer control design for dual clutch transmission powertrains.

Data flow: TOML -> :mod:`dctctrl.params` -> :mod:`dctctrl.powertrain` (the
component graph) -> :mod:`dctctrl.assembly` (CasADi ``f(x, u, p)``) ->
:mod:`dctctrl.simulate` (hybrid engagement) and :mod:`dctctrl.linear` (modes, Bode)
-> :mod:`dctctrl.ocp` (optimal line pressure) and :mod:`dctctrl.compare`.

The Python API of the three workflows (:mod:`dctctrl.api`)::

    import dctctrl
    r = dctctrl.simulate("reference", "5MPa")      # Engagement; dctctrl simulate
    front = dctctrl.saved_front("reference")       # Front; dctctrl optimize's result
    cmp = dctctrl.compare("reference", quick=True) # Comparison; dctctrl compare
    st = dctctrl.spread("reference", ["5MPa"], n=8) # SpreadStudy; dctctrl spread

``dctctrl.simulate``, ``dctctrl.optimize`` and ``dctctrl.compare`` are the modules of
those workflows, and calling one runs it (:mod:`dctctrl.workflows`). They and the
result classes load on first use, so ``import dctctrl`` stays quick.
"""

import importlib

from dctctrl.params import load, reference
from dctctrl.powertrain import build

#: Loaded on first use: the callable workflow modules and the API's results.
_WORKFLOWS = ("simulate", "optimize", "compare", "spread")
_API = ("Comparison", "Engagement", "Front", "SpreadStudy", "saved_front")

__all__ = ["Comparison", "Engagement", "Front", "SpreadStudy", "build", "compare", "load", "optimize", "reference",
           "saved_front", "simulate", "spread"]
__version__ = "0.1.0"


def __getattr__(name):
    if name in _WORKFLOWS:
        return importlib.import_module(f"dctctrl.{name}")
    if name in _API:
        return getattr(importlib.import_module("dctctrl.api"), name)
    raise AttributeError(f"module 'dctctrl' has no attribute {name!r}")
