"""The robot presets: one JSON file each here (the file name is the preset's name; robocal.kinematics loads them).

This module imports nothing, so the command-line parser and the rig configuration can name the default robot
without loading numpy.
"""

DEFAULT_ROBOT = "HSR-JR680"  # the preset used when none is named (the paper's robot)
