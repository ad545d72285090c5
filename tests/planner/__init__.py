"""Tests of planner: the grid, the search, smoothing and timing."""
