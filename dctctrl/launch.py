"""The ``dctctrl`` console script: a note on a terminal from the first moment, then :func:`dctctrl.cli.main`.

The command line imports CasADi, python-control, SciPy and matplotlib before it can
parse its arguments: two seconds or more on a busy two-core machine. A long command
(:data:`LONG`) on a terminal would show nothing meanwhile, so this entry point writes
``dctctrl compare: loading`` to stderr before that import and clears it after; the
command's own progress bar (:mod:`dctctrl.progress`) follows. On a pipe or file it
writes nothing: a log gets the command's own lines only.
"""

from __future__ import annotations

import sys

#: Subcommands that run long enough to report progress.
LONG = ("calibrate", "compare", "optimize", "run", "sweep", "bench")


def main(argv: list[str] | None = None) -> int:
    """Run ``dctctrl ARGS`` (see :mod:`dctctrl.cli`); returns the exit code."""
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if not a.startswith("-")), None)
    note = command in LONG and _isatty(sys.stderr)
    if note:
        sys.stderr.write(f"dctctrl {command}: loading\r")
        sys.stderr.flush()
    from dctctrl import cli

    if note:
        sys.stderr.write("\r\x1b[K")  # the command's bar or error starts on a clean line
        sys.stderr.flush()
    return cli.main(argv)


def _isatty(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


if __name__ == "__main__":
    sys.exit(main())
