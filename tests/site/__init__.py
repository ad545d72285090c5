"""Tests of mission.site: the site file, its text, units, schedule and calendar."""
