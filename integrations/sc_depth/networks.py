"""Moved to :mod:`integrations.sc_depth.model.networks` (the model sits together); kept for old imports."""
from .model.networks import *  # noqa: F403
from .model.networks import __all__  # noqa: F401
