"""Scenes with predictions (:mod:`.drawing`), plots (:mod:`.plots`); matplotlib lives here."""
