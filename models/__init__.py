"""The parameter sets and Table 1 targets shipped with dctctrl (data files only, see README.md)."""
