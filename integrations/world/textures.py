"""Textures of the synthetic world: the photographs bundled with scikit-image, as mip pyramids.

Only images that ``skimage.data`` ships inside the package are used (they load offline; the
ones it would fetch from the network, e.g. ``eagle`` or ``lily``, are not). Grey materials are
made seamless by mirror tiling and normalised to mean 1, so a per-object tint sets the colour
and the photograph only contributes structure; posters keep their colours and cover one face
exactly.

Coordinates: a texture is addressed in *level-0 texel units* ``(U, V)``, texel ``k`` spanning
``[k, k+1)``; level ``l`` is ``2**l`` times coarser and the OpenCV pixel coordinate of ``U`` in it
is ``U / 2**l - 0.5``. Filtering is trilinear: bilinear within the two mip levels around the
per-sample level of detail, blended linearly.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

# Texture ids (index into the tuple returned by ``load_textures``).
GRAVEL, GRASS, BRICK, CONCRETE, PAVING, PAINT = 0, 1, 2, 3, 4, 5
POSTERS = (6, 7, 8, 9, 10, 11)  # astronaut, coffee, chelsea, rocket, hubble, page

_REMAP_COLS = 1024  # cv2.remap wants maps narrower than SHRT_MAX: sample in rows of this width


@dataclass(frozen=True)
class Texture:
    """A mip pyramid.

    Attributes:
        name: the ``skimage.data`` image it comes from (or a procedural name).
        levels: level 0 first, each float32 (h, w) or (h, w, 3), halving in size.
        wrap: tile the texture (True) or clamp at its border (False).
    """

    name: str
    levels: tuple[np.ndarray, ...]
    wrap: bool

    @property
    def size(self) -> tuple[int, int]:
        """(height, width) of level 0 in texels."""
        return self.levels[0].shape[0], self.levels[0].shape[1]


def pyramid(image: np.ndarray, min_size: int = 4) -> tuple[np.ndarray, ...]:
    """Mip levels of ``image`` ((h, w) or (h, w, C), float32 or uint8) by 2x2 area averaging."""
    levels = [np.ascontiguousarray(image)]
    while min(levels[-1].shape[:2]) >= 2 * min_size:
        h, w = levels[-1].shape[:2]
        levels.append(cv2.resize(levels[-1], (w // 2, h // 2), interpolation=cv2.INTER_AREA))
    return tuple(levels)


def _grey_material(image: np.ndarray, contrast: float, rotate: bool = False) -> np.ndarray:
    """Seamless grey texture with mean 1: mirror-tiled 2x2, contrast scaled about the mean."""
    grey = image.astype(np.float32)
    if rotate:
        grey = np.ascontiguousarray(np.rot90(grey))
    grey = np.concatenate([grey, grey[:, ::-1]], axis=1)
    grey = np.concatenate([grey, grey[::-1]], axis=0)
    grey = grey / grey.mean()
    return 1.0 + contrast * (grey - 1.0)


def _poster(image: np.ndarray) -> np.ndarray:
    """RGB float32 in [0, 1], at most 512 texels wide."""
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    image = image[..., :3].astype(np.float32) / 255.0
    h, w = image.shape[:2]
    if w > 512:
        image = cv2.resize(image, (512, round(h * 512 / w)), interpolation=cv2.INTER_AREA)
    return image


@functools.lru_cache(maxsize=1)
def load_textures() -> tuple[Texture, ...]:
    """The world's textures, indexed by the module's ids (cached; loads offline)."""
    from skimage import data

    greys = [
        ("gravel", _grey_material(data.gravel(), 0.75)),
        ("grass", _grey_material(data.grass(), 0.8)),
        ("brick", _grey_material(data.brick(), 0.9, rotate=True)),
        ("moon", _grey_material(data.moon(), 0.6)),
        ("brick_paving", _grey_material(data.brick(), 0.5)),
        ("gravel_fine", _grey_material(data.gravel(), 0.12)),
    ]
    posters = [
        ("astronaut", data.astronaut()), ("coffee", data.coffee()), ("chelsea", data.chelsea()),
        ("rocket", data.rocket()), ("hubble_deep_field", data.hubble_deep_field()), ("page", data.page()),
    ]
    textures = [Texture(name, pyramid(img.astype(np.float32)), wrap=True) for name, img in greys]
    textures += [Texture(name, pyramid(_poster(img)), wrap=False) for name, img in posters]
    return tuple(textures)


def remap(image: np.ndarray, x: np.ndarray, y: np.ndarray, wrap: bool) -> np.ndarray:
    """Bilinear samples of ``image`` at OpenCV pixel coordinates (x, y).

    Args:
        image: float32 or uint8 (h, w) or (h, w, C), C <= 4.
        x, y: (N,) float32 pixel coordinates (pixel centres at integers).
        wrap: periodic addressing (coordinates are reduced modulo the size first, since
            cv2.remap works in 16-bit fixed point); otherwise clamp to the border.

    Returns:
        (N,) or (N, C) samples, same dtype as ``image``.
    """
    n = x.shape[0]
    h, w = image.shape[:2]
    if wrap:
        x, y = np.mod(x, w), np.mod(y, h)
    rows = -(-n // _REMAP_COLS)
    mx = np.zeros(rows * _REMAP_COLS, np.float32)
    my = np.zeros(rows * _REMAP_COLS, np.float32)
    mx[:n], my[:n] = x, y
    mx, my = mx.reshape(rows, _REMAP_COLS), my.reshape(rows, _REMAP_COLS)
    border = cv2.BORDER_WRAP if wrap else cv2.BORDER_REPLICATE
    out = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=border)
    return out.reshape(rows * _REMAP_COLS, *image.shape[2:])[:n]


def sample_trilinear(tex: Texture, u: np.ndarray, v: np.ndarray, lod: np.ndarray) -> np.ndarray:
    """Trilinear (mip-mapped bilinear) samples of one texture.

    Args:
        tex: the texture.
        u, v: (N,) level-0 texel coordinates (texel k spans [k, k+1)).
        lod: (N,) level of detail, log2 of the sample footprint in level-0 texels.

    Returns:
        (N, C) float32 (C = 1 for grey textures, 3 for colour).
    """
    top = len(tex.levels) - 1
    lod = np.clip(lod, 0.0, top)
    lo = np.minimum(lod.astype(np.int64), max(top - 1, 0))
    frac = (lod - lo).astype(np.float32)[:, None]
    channels = 1 if tex.levels[0].ndim == 2 else tex.levels[0].shape[2]
    out = np.empty((u.shape[0], channels), np.float32)
    for level in np.flatnonzero(np.bincount(lo)):
        sel = np.nonzero(lo == level)[0]
        pair = []
        for lv in (level, min(level + 1, top)):
            scale = 0.5 ** lv
            s = remap(tex.levels[lv], u[sel] * scale - 0.5, v[sel] * scale - 0.5, tex.wrap)
            pair.append(s.reshape(sel.shape[0], channels).astype(np.float32, copy=False))
        out[sel] = pair[0] + (pair[1] - pair[0]) * frac[sel]
    return out


def sample_many(textures: tuple[Texture, ...], ids: np.ndarray, u: np.ndarray, v: np.ndarray,
                lod: np.ndarray) -> np.ndarray:
    """Trilinear samples where each sample names its texture (grey broadcast to RGB).

    Args:
        textures: the texture tuple.
        ids: (N,) int texture id per sample.
        u, v: (N,) level-0 texel coordinates.
        lod: (N,) level of detail in level-0 texels (log2).

    Returns:
        (N, 3) float32.
    """
    out = np.empty((ids.shape[0], 3), np.float32)
    for k in np.flatnonzero(np.bincount(ids)):
        sel = np.nonzero(ids == k)[0]
        out[sel] = sample_trilinear(textures[int(k)], u[sel], v[sel], lod[sel])
    return out
