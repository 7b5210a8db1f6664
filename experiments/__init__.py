"""One runnable entry per paper table, figure or study: ``dctctrl run NAME``.

Every module ``NAME`` here with a name matching ``^[a-z][a-z0-9_]*$`` defines
``run(out, quick=False) -> dict``; :func:`dctctrl.cli.experiment_names` lists them.
"""
