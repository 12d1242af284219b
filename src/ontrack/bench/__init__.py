"""Benchmarks that print their figures.

``python -m ontrack.bench losses`` (the three losses) and ``python -m ontrack.bench attack`` (the
scene attack against one forward pass of the small AutoBots).
"""
