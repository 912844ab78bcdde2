"""Quaternions, rigid transforms and camera calibration: pure numpy, no I/O."""
