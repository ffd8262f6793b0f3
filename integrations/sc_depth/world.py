"""Moved to :mod:`integrations.world` (the world is a dataset, not part of SC-Depth); kept for old imports."""
from ..world.dataset import build_parser, main, render_sequence, render_world

__all__ = ["render_world", "render_sequence", "build_parser", "main"]
