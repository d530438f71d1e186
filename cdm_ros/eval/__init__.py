"""Evaluation: metrics, paper tables, particle-filter baseline, reports."""
