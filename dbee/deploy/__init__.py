"""Deployment: exported policies and the MAVLink runtime for ArduPilot."""
