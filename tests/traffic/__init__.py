"""Tests of mission.traffic: conflicts and execution by precedence."""
