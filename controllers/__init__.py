"""The pressure profiles shipped with dctctrl (data files only)."""
