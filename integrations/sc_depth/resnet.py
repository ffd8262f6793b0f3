"""Moved to :mod:`integrations.sc_depth.model.resnet` (the model sits together); kept for old imports."""
from .model.resnet import *  # noqa: F403
from .model.resnet import __all__  # noqa: F401
