"""Tests of mission.retention: which records expire, pruning them, the state kept bounded."""
