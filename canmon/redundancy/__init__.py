"""Analytical redundancy: robust statistics, the learned residual model (each channel from the
other eight), the lever's own model, and the CNN's residual plane made of both."""
