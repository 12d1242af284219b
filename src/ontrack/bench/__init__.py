"""Benchmarks that print their figures: ``python -m ontrack.bench losses`` and ``python -m ontrack.bench attack``."""
