"""Hydra configuration of ``ontrack train`` / ``ontrack finetune`` (package data, see README)."""
