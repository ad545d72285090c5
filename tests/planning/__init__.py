"""Tests of mission.planning: ordering, the fleet split, legs, the plan, workers, zones."""
