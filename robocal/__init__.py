"""robocal: the numerical core of the calibration workbench (numpy/scipy only)."""

__version__ = "0.1.0"
