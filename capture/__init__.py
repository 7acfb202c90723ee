"""Capture: calibration of the camera rig and speckle stereo reconstruction."""
