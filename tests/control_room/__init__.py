"""Tests of mission.sites: many sites and the control room, on loopback and across hosts (the
folder is not named sites: tests/sites.py is the helper that makes sites)."""
