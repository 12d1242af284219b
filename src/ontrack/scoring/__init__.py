"""Scores of predictions on samples (:mod:`.scores`) and their statistics (:mod:`.stats`)."""
