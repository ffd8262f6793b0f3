"""Integrations of augundo with training code (SC-Depth)."""
