"""The data shipped with dctctrl, found through :mod:`importlib.resources`.

``models/``, ``controllers/`` and ``experiments/`` sit at the top of the
repository and are installed as the subpackages ``dctctrl.models``,
``dctctrl.controllers`` and ``dctctrl.experiments`` (setuptools ``package-dir``
in ``pyproject.toml``). A checkout with an editable install and an installed
wheel therefore load their files the same way, by package name, never relative
to this file.
"""

from __future__ import annotations

import re
from importlib.resources import files
from pathlib import Path

#: The form of an experiment name: a module of ``dctctrl.experiments``, not a path.
EXPERIMENT_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def package_dir(package: str) -> Path:
    """The folder holding the files of the data subpackage ``package``.

    Parameters
    ----------
    package : str
        A dotted package name, e.g. ``"dctctrl.models"``.

    Returns
    -------
    pathlib.Path
        The installed folder (in a checkout, the top-level folder it maps to).

    Raises
    ------
    ImportError
        dctctrl is installed in a form without a folder on disk (e.g. zipped).
    """
    root = files(package)
    if not isinstance(root, Path):
        raise ImportError(f"{package}: dctctrl must be installed as files on disk, not as an archive ({root})")
    return root


def experiment_names() -> list[str]:
    """The experiments ``dctctrl run`` accepts: the module names of ``dctctrl.experiments``, sorted.

    Returns
    -------
    list of str
        Stems of the ``.py`` files in the package that match :data:`EXPERIMENT_NAME`.
    """
    return sorted(f.name[:-3] for f in files("dctctrl.experiments").iterdir()
                  if f.name.endswith(".py") and EXPERIMENT_NAME.match(f.name[:-3]))
