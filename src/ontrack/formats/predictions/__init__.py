"""Prediction files of any model: reading, validating and matching them to samples."""
