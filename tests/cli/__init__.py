"""Tests of mission.cli: the patrol command, and its processes stopped by a signal."""
