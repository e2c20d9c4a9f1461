"""Experiment entry points (CLI, sweeps, reports)."""
