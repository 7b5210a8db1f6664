"""Callable workflow modules: ``dctctrl.simulate(...)`` runs a simulation and ``dctctrl.simulate.Simulator`` stays.

The modules :mod:`dctctrl.simulate`, :mod:`dctctrl.optimize`, :mod:`dctctrl.compare` and
:mod:`dctctrl.spread` implement the workflows, and the Python API (:mod:`dctctrl.api`) has one function
of the same name for each. A package attribute cannot be both the submodule and the
function, so each of those modules ends with :func:`callable_module`: its class becomes
:class:`WorkflowModule`, and calling the module calls :func:`dctctrl.api.simulate`
(``optimize``, ``compare``). Every attribute of the module is unchanged.

This module imports nothing of dctctrl at import time: the modules it makes callable
import it, and :mod:`dctctrl.api` (which imports them) is loaded at the first call.
"""

from __future__ import annotations

import sys
import types


class WorkflowModule(types.ModuleType):
    """A module that is also a function: ``module(*args, **kwargs)`` is ``dctctrl.api.<name>(*args, **kwargs)``."""

    def __call__(self, *args, **kwargs):
        from dctctrl import api

        return getattr(api, self.__name__.rpartition(".")[2])(*args, **kwargs)


def callable_module(name: str) -> None:
    """Make the imported module ``name`` (``dctctrl.simulate``, ...) a :class:`WorkflowModule`."""
    sys.modules[name].__class__ = WorkflowModule
