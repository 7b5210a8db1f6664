"""Exceptions that the command line turns into one-line messages and exit codes."""


class InputError(ValueError):
    """Bad user input: a parameter file, a target file or an option.

    The message is one line that names the field and the file. The command line
    prints it and exits with code 2.
    """


class SolverError(RuntimeError):
    """A numerical solver failed; the message says where and what to try."""
