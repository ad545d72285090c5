"""Tests of mission.service: its pure core, operator control, blockages, faults, truth."""
