"""Tests of mission.views: the Foxglove live view."""
