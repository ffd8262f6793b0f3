"""The synthetic driving world: a dataset with exact depth and poses that any integration can read.

Modules: :mod:`.dataset` (``render_world``, the command line), :mod:`.scene` (road, camera path,
layout, moving cars), :mod:`.build` (one sequence's scene: lighting, ground map), :mod:`.render`
(intrinsics, ray casting), :mod:`.shade` (materials, light, sky), :mod:`.textures` (scikit-image
textures, mip pyramids), :mod:`.worker` (the child process of parallel rendering), and
:mod:`.layout` (the reader of SC-Depth's prepared folder layout, which the world writes and which
KITTI prepared by SC-Depth also has).

``python -m integrations.world --out DIR`` renders one (see docs/world.md).
"""
from .dataset import render_sequence, render_world

__all__ = ["render_world", "render_sequence"]
