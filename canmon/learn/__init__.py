"""Commissioning: fit a model bundle to an engine from its own healthy recordings, and validate it."""
