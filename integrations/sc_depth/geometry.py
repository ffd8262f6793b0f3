"""Moved to :mod:`integrations.sc_depth.model.geometry` (the model sits together); kept for old imports."""
from .model.geometry import *  # noqa: F403
from .model.geometry import __all__  # noqa: F401
