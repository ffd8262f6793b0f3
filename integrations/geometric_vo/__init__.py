"""Geometric monocular visual odometry with OpenCV (FAST/ORB + Lucas-Kanade, five-point RANSAC, recoverPose).

The VISO2-M row of DeepVO's Table II: no training, runs in seconds. :mod:`.vo` (the method),
:mod:`.evaluate` (``python -m integrations.geometric_vo eval``); docs/odometry_baselines.md.
"""
