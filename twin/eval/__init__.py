"""Evaluation: episode metrics, confidence intervals, fixed-seed runs and their reports."""
