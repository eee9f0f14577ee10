"""Closed-loop simulation: the FEST18 plant, sensors, runner, metrics, sessions, validation."""
