"""Results folders that never touch what dctctrl did not write.

Every results folder dctctrl writes holds the marker file :data:`MARKER`. A
command may write to a results folder path only if nothing is there, if it is
an empty folder, or if it is a folder with the marker (one that dctctrl wrote
before and may now replace or, for a sweep, resume). Anything else is bad input
(:class:`~dctctrl.errors.InputError`, exit code 2) and is left as it is.

No matplotlib here: sweep worker processes import this module.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from dctctrl.errors import InputError

#: The file that marks a folder as a dctctrl results folder.
MARKER = ".dctctrl-results"
MARKER_TEXT = ("This folder was written by dctctrl. The next run with the same results folder replaces it "
               "(a sweep adds to it); delete this file to keep dctctrl from touching the folder.\n")


def is_results_folder(path: str | Path) -> bool:
    """Whether ``path`` is a real folder (not a symlink) that holds the marker file."""
    path = Path(path)
    return path.is_dir() and not path.is_symlink() and (path / MARKER).is_file()


def check_target(path: str | Path) -> None:
    """Refuse a results folder path that holds anything dctctrl did not write.

    Parameters
    ----------
    path : str or Path
        The results folder a command is about to write.

    Raises
    ------
    InputError
        ``path`` is a file or a symlink, a non-empty folder without :data:`MARKER`, or
        cannot be a folder (a parent is a file, the folder cannot be read); one line
        naming it. Nothing is changed.
    """
    path = Path(path)
    if not os.path.lexists(path):
        parent = path.parent
        while not os.path.lexists(parent) and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise InputError(f"results folder {path}: {parent} is not a folder; nothing was changed")
        return
    if path.is_symlink() or not path.is_dir():
        raise InputError(f"results folder {path}: exists and is not a folder; nothing was changed")
    if (path / MARKER).is_file():
        return
    try:
        empty = not any(path.iterdir())
    except OSError as exc:
        raise InputError(f"results folder {path}: cannot be read ({exc.strerror}); nothing was changed") from None
    if not empty:
        raise InputError(f"results folder {path}: not empty and not written by dctctrl (no {MARKER} file); "
                         "give another --out or an empty folder; nothing was changed")


def mark(folder: str | Path) -> None:
    """Write :data:`MARKER` into ``folder`` (a folder this run writes)."""
    marker = Path(folder) / MARKER
    if not marker.is_file():
        marker.write_text(MARKER_TEXT)


@contextmanager
def results_folder(path: str | Path):
    """Write a results folder atomically, replacing only a folder that dctctrl wrote.

    Checks ``path`` with :func:`check_target`, then yields a marked temporary
    sibling folder. On success the sibling takes the place of ``path`` by
    renames: an existing ``path`` is first renamed aside, the new folder renamed
    into place, and only then the old one removed; so ``path`` is at every moment
    either the complete old or the complete new folder. On any exception the
    sibling is removed and ``path`` is untouched.

    Raises
    ------
    InputError
        ``path`` holds something dctctrl did not write (checked before and after the run).
    """
    path = Path(path)
    check_target(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    except OSError as exc:
        raise InputError(f"results folder {path}: cannot be created ({exc.strerror})") from None
    try:
        mark(tmp)
        yield tmp
        check_target(path)  # the folder may have been created or filled during the run
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if os.path.lexists(path):
        old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old.", dir=path.parent))
        os.rename(path, old / path.name)
    try:
        os.rename(tmp, path)
    except BaseException:
        if old is not None:
            os.rename(old / path.name, path)
            shutil.rmtree(old, ignore_errors=True)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
