"""Moved to :mod:`integrations.world.layout` (shared by every integration); kept for old imports."""
from ..world.layout import *  # noqa: F403
from ..world.layout import __all__  # noqa: F401
