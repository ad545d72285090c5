"""Tests of mission.audit: a mission's MCAP record and its audit."""
