"""Tests of mission.results: measures, grades, the ledger, alarms, reports."""
