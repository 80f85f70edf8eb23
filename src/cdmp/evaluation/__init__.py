"""Metrics, the benchmark runner, tables and plots."""
