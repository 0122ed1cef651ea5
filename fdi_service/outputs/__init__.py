"""Outputs of the monitor: alerts and telemetry (alerts.py), Rerun logging, replay reports."""
