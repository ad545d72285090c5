"""Tests of mission.console: its pure core, and the console in a real browser."""
