"""Workspace geometry, camera calibration and RGB-D fusion into orthographic heightmaps."""
