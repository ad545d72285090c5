"""Tests of mission.vda: orders (base and horizon) and the rules for robots' reports."""
