"""Benchmarks that print their figures: ``python -m ontrack.bench losses``."""
