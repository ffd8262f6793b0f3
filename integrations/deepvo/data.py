"""DeepVO's training data: sub-sequences of random length with their ground-truth relative poses.

The paper: "trajectories are segmented to different lengths to generate more data for training".
Here every step draws ONE length L (frames, uniform in ``[min_length, max_length]``) and B start frames
(uniform over every start that fits, across the training sequences in proportion to their starts), so a
batch stacks without padding. The sequences and the frame limit are the SC-Depth trainer's
(``--train-sequences``, ``--max-frames``, read by :mod:`integrations.world.layout`), so both methods see
the same frames. Labels: ``rel_t = inv(P_t) @ P_t+1`` (frame t+1 in frame t) of ``poses.txt``, as
``[tx, ty, tz, rx, ry, rz]`` with :func:`integrations.sc_depth.model.geometry.euler2mat`'s angles.

``--aug photometric``: augundo's colour ops (the supplement's ranges: brightness, contrast, saturation
0.5-1.5, hue +-0.1), drawn once per clip and replayed on each of its frames (a clip keeps one exposure, as
each world sequence has its own), and its occlusion op (5x5 patches at 0.1-0.5% of the pixels) drawn per
frame. No geometric op: a flip or a rotation of the frames would change the pose label.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

import augundo

from ..world.layout import Sequence, _sequences, check_frame_size, image_tensor, load_image

__all__ = ["mat2euler", "pose_vectors", "vectors_to_poses", "Clips", "load_frames", "PhotometricAug",
           "training_clips", "validation_clips", "AUGS"]

AUGS = ("none", "photometric")


def mat2euler(rot: np.ndarray) -> np.ndarray:
    """Euler angles ``[rx, ry, rz]`` of rotations ``R = Rx(rx) Ry(ry) Rz(rz)``, the inverse of ``euler2mat``.

    Args:
        rot: (N, 3, 3) rotation matrices.

    Returns:
        (N, 3) float64 radians, ry in [-pi/2, pi/2].
    """
    r = np.asarray(rot, dtype=np.float64)
    ry = np.arcsin(np.clip(r[:, 0, 2], -1.0, 1.0))
    rx = np.arctan2(-r[:, 1, 2], r[:, 2, 2])
    rz = np.arctan2(-r[:, 0, 1], r[:, 0, 0])
    return np.stack([rx, ry, rz], axis=1)


def pose_vectors(poses: np.ndarray) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses -> (N - 1, 6) relative pose vectors of frame t+1 in frame t."""
    from ..sc_depth.metrics import relative_poses

    rel = relative_poses(poses)
    return np.concatenate([rel[:, :3, 3], mat2euler(rel[:, :3, :3])], axis=1)


def vectors_to_poses(vectors: np.ndarray | Tensor) -> np.ndarray:
    """(N - 1, 6) relative pose vectors -> (N, 4, 4) camera-to-world poses chained from the identity."""
    from ..sc_depth.metrics import chain_relative_poses
    from ..sc_depth.model.geometry import pose_vec2mat

    v = torch.as_tensor(np.asarray(vectors), dtype=torch.float64).reshape(-1, 6)
    rel = np.tile(np.eye(4), (v.shape[0], 1, 1))
    rel[:, :3, :] = pose_vec2mat(v).numpy()
    return chain_relative_poses(rel)


def load_frames(seq: Sequence, size: tuple[int, int]) -> Tensor:
    """Every frame of ``seq`` at ``size``: (N, 3, H, W) float32 in [0, 1] (small worlds fit in memory)."""
    images = []
    for f in seq.frames:
        image = load_image(f)
        check_frame_size(seq, f, image)  # one cam.txt for the stored size, as the other readers check
        images.append(image_tensor(image, size))
    return torch.stack(images)


@dataclass
class Clips:
    """Sequences held in memory and the sampler of their sub-sequences.

    Attributes:
        names: the sequences' names.
        frames: per sequence, (N, 3, H, W) float32 in [0, 1].
        labels: per sequence, (N - 1, 6) float32 relative pose vectors.
    """

    names: list[str]
    frames: list[Tensor]
    labels: list[Tensor]

    @classmethod
    def from_sequences(cls, seqs: list[Sequence], size: tuple[int, int]) -> Clips:
        for s in seqs:
            if s.poses is None:
                raise ValueError(f"{s.folder}: no poses.txt; DeepVO is supervised and needs ground-truth poses")
        return cls([s.name for s in seqs], [load_frames(s, size) for s in seqs],
                   [torch.from_numpy(pose_vectors(s.poses)).float() for s in seqs])

    def mean_rgb(self) -> Tensor:
        """(3,) mean colour over every frame (the paper's preprocessing)."""
        total = sum(f.sum(dim=(0, 2, 3)).double() for f in self.frames)
        count = sum(f.shape[0] * f.shape[2] * f.shape[3] for f in self.frames)
        return (total / count).float()

    def draw(self, batch: int, min_length: int, max_length: int, generator: torch.Generator
             ) -> tuple[int, list[tuple[int, int]]]:
        """One length L in ``[min_length, max_length]`` (capped at the longest sequence) and B (sequence, start)
        pairs, uniform over every start where L frames fit.

        Raises:
            ValueError: when no sequence has ``min_length`` frames.
        """
        longest = max(f.shape[0] for f in self.frames)
        if longest < min_length:
            raise ValueError(f"the training sequences have at most {longest} frames, fewer than --min-length "
                             f"{min_length}")
        length = int(torch.randint(min_length, min(max_length, longest) + 1, (), generator=generator))
        starts = [max(0, f.shape[0] - length + 1) for f in self.frames]  # starts that fit, per sequence
        picks = []
        for k in torch.randint(0, sum(starts), (batch,), generator=generator).tolist():
            i = 0
            while k >= starts[i]:
                k -= starts[i]
                i += 1
            picks.append((i, k))
        return length, picks

    def mean_pose(self) -> Tensor:
        """(6,) mean label over every step of every sequence (the pose head's initial bias)."""
        return torch.cat(self.labels).double().mean(0).float()

    def sample(self, batch: int, min_length: int, max_length: int, generator: torch.Generator
               ) -> tuple[Tensor, Tensor]:
        """B clips of one random length L (:meth:`draw`): frames (B, L, 3, H, W) and labels (B, L - 1, 6)."""
        length, picks = self.draw(batch, min_length, max_length, generator)
        frames = torch.stack([self.frames[i][k:k + length] for i, k in picks])
        labels = torch.stack([self.labels[i][k:k + length - 1] for i, k in picks])
        return frames, labels

    def windows(self, length: int) -> list[tuple[Tensor, Tensor]]:
        """Consecutive clips of ``length`` frames sharing their end frames (validation), with labels."""
        out = []
        for f, y in zip(self.frames, self.labels):
            for s in range(0, max(1, f.shape[0] - 1), length - 1):
                e = min(s + length, f.shape[0])
                if e - s >= 2:
                    out.append((f[None, s:e], y[None, s:e - 1]))
        return out


def training_clips(data: str | Path, size: tuple[int, int], sequences: list[str] | None,
                   max_frames: int | None) -> Clips:
    """The SC-Depth trainer's training sequences and frame limit, in memory, with labels."""
    return Clips.from_sequences(_sequences(Path(data), "train", sequences, max_frames), size)


def validation_clips(data: str | Path, size: tuple[int, int], max_frames: int | None) -> Clips | None:
    """The ``val`` split's sequences (at most ``max_frames`` frames each), or None without a val split."""
    root = Path(data)
    if not (root / "val.txt").is_file():
        return None
    seqs = _sequences(root, "val", None, max_frames)
    seqs = [s for s in seqs if s.poses is not None]
    return Clips.from_sequences(seqs, size) if seqs else None


class PhotometricAug:
    """``--aug photometric``: colour per clip (replayed over its frames), patch removal per frame.

    Args:
        occlusion: also remove patches (the supplement's RMI).
    """

    def __init__(self, occlusion: bool = True) -> None:
        self.colour = augundo.Pipeline([augundo.Brightness((0.5, 1.5)), augundo.Contrast((0.5, 1.5)),
                                        augundo.Saturation((0.5, 1.5)), augundo.Hue((-0.1, 0.1))])
        self.occlusion = augundo.Pipeline([augundo.PatchRemoval((0.001, 0.005), size=5)]) if occlusion else None

    def __call__(self, frames: Tensor, generator: torch.Generator) -> Tensor:
        """(B, T, 3, H, W) in [0, 1] -> augmented frames, same shape (a new tensor)."""
        b, t = frames.shape[:2]
        first, record = self.colour({"image": frames[:, 0]}, generator=generator)
        out = [first["image"]] + [self.colour.replay({"image": frames[:, k]}, record)["image"] for k in range(1, t)]
        x = torch.stack(out, dim=1)
        if self.occlusion is not None:
            x = self.occlusion({"image": x.flatten(0, 1)}, generator=generator)[0]["image"].reshape(x.shape)
        return x
