"""Moved to :mod:`integrations.sc_depth.model.losses` (the model sits together); kept for old imports."""
from .model.losses import *  # noqa: F403
from .model.losses import __all__  # noqa: F401
