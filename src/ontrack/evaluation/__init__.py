"""Evaluation: scoring checkpoints or predictions files, statistics, reports and figures.

Reports and plots read the per-sample tables that scoring writes; they never recompute metrics.
"""
