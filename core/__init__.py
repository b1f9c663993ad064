"""Pure algorithms of Nudge: numpy, scipy, OpenCV, numba, scikit-learn; no robot, web or viewer code."""
