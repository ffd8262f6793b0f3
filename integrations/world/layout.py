"""Reading SC-Depth's prepared layout: real KITTI prepared by SC-Depth, or the synthetic world.

The layout (SC-SfMLearner-Release ``data/prepare_train_data.py``; :mod:`integrations.world`
writes the same)::

    root/train.txt, val.txt[, test.txt]   scene folder names, one a line
    root/<scene>/*.jpg (or .png)          frames, by number (0.jpg, 1.jpg, ... or 000000.jpg; frame_2 before frame_10)
    root/<scene>/cam.txt                  3x3 intrinsics at the stored frame size
    root/<scene>/<frame>.npy              optional depth beside each frame (float32 metres, 0 = none)
    root/<scene>/poses.txt                optional, KITTI odometry: 12 numbers a line, 3x4 camera-to-world

Resizing follows SC-Depth's loaders (``RescaleTo`` / the preparation script): row 0 of K
(fx, cx) is scaled by W / W0 and row 1 (fy, cy) by H / H0. This is not the half-pixel-exact
rescaling (cx' = (cx + 0.5) W / W0 - 0.5); the difference is at most half a pixel of principal
point and is kept for parity with SC-Depth.
Images are resized with area averaging when shrinking and bilinearly when enlarging; depth with
nearest neighbour (never mixing depths across an edge; 0 stays "invalid").
"""
from __future__ import annotations

import functools
import re
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from .. import args

__all__ = ["IMAGE_SUFFIXES", "check_size", "check_world", "read_split", "eval_sequences",
           "Sequence", "read_sequence", "load_image", "load_depth",
           "scale_intrinsics", "resize_image", "image_tensor", "depth_tensor", "TripletDataset", "FrameDataset", "validation_frames",
           "stored_frame_size", "check_frame_size"]

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


def check_size(size: tuple[int, int]) -> tuple[int, int]:
    """(H, W) as ints; ValueError naming ``size`` unless both are positive multiples of 32."""
    try:
        h, w = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ValueError(f"size must be a pair (H, W), got {size!r}") from None
    args.check_size((h, w))
    return h, w


def _read_text(path: Path, what: str) -> str:
    """A text file's contents (UTF-8; a byte-order mark is dropped); ValueError naming it if it is
    binary (not a text ``what``) or cannot be read."""
    try:
        return path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file (expected {what})") from None
    except OSError as err:  # unreadable, a directory, a symlink loop
        raise ValueError(f"cannot read {path} ({err.strerror or err})") from None


def read_split(root: str | Path, split: str, required: bool = False) -> list[str]:
    """Scene names listed in ``root/<split>.txt`` (blank lines skipped).

    Raises:
        FileNotFoundError: naming the split file if it is missing.
        ValueError: with ``required``, naming the split file if it lists no scene.
    """
    path = Path(root) / f"{split}.txt"
    if not path.is_file():
        raise FileNotFoundError(f"split file {path} not found (expected one scene folder name a line)")
    names = [line.strip() for line in _read_text(path, "one scene folder name a line").splitlines() if line.strip()]
    twice = args.repeated(names)
    if twice:  # it would be trained on or evaluated twice
        raise ValueError(f"split file {path} lists {', '.join(twice)} more than once")
    if required and not names:
        raise ValueError(f"split file {path} lists no scene folders (expected one name a line)")
    return names


def check_world(root: str | Path, sequences: list[str] | None = None) -> None:
    """Before a study starts its runs (each of which would fail on its own): ``root`` is a folder with
    a ``train.txt`` and a ``test.txt`` that lists scenes, and each listed scene (and each of
    ``sequences``, the ones named on the command line) is a folder there. The runs read the
    scenes themselves; this only catches a wrong or unprepared ``--data`` at once.

    Raises:
        FileNotFoundError / ValueError: one line naming what is missing.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"--data {root}: no such folder")
    names = [*read_split(root, "train"), *read_split(root, "test", required=True), *(sequences or [])]
    missing = [n for n in dict.fromkeys(names) if not (root / n).is_dir()]
    if missing:
        raise FileNotFoundError(f"--data {root}: no scene folder {', '.join(missing)} (named in its split files "
                                "or on the command line)")


def eval_sequences(root: str | Path, sequences: list[str] | None) -> list[str]:
    """The sequences an eval scores: the given ones, else ``root``'s test.txt; ValueError for a name
    given twice (its depth and odometry would count twice in the means)."""
    names = list(sequences or read_split(root, "test", required=True))
    problem = args.named_twice("--sequences", names)
    if problem:
        raise ValueError(problem)
    return names


@dataclass(frozen=True)
class Sequence:
    """One scene folder.

    Attributes:
        name: the folder's name.
        folder: its path.
        frames: sorted image paths (.jpg/.jpeg/.png).
        K: (3, 3) float64 intrinsics at the stored frame size.
        poses: (N, 4, 4) float64 camera-to-world poses, or None without poses.txt.
        depth: the .npy beside each frame, or None unless every frame has one.
    """

    name: str
    folder: Path
    frames: list[Path]
    K: np.ndarray
    poses: np.ndarray | None
    depth: list[Path] | None

    def __len__(self) -> int:
        return len(self.frames)


def _read_intrinsics(path: Path) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: every scene folder needs its 3x3 intrinsics in cam.txt")
    text = _read_text(path, "a 3x3 intrinsics matrix")
    try:
        with warnings.catch_warnings():  # an empty file is reported below, not as a numpy warning
            warnings.simplefilter("ignore", UserWarning)
            values = np.loadtxt(text.splitlines(), dtype=np.float64, ndmin=1).ravel()
    except ValueError as err:
        raise ValueError(f"{path} is malformed: expected a 3x3 matrix of numbers ({err})") from None
    if values.size != 9 or not np.all(np.isfinite(values)):
        raise ValueError(f"{path} is malformed: expected 9 finite numbers (a 3x3 matrix), got {values.size}")
    K = values.reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] != 0 or not np.allclose(K[2], [0, 0, 1]):
        raise ValueError(f"{path} is not an intrinsics matrix (need fx, fy > 0, rows [fx s cx], [0 fy cy], "
                         f"[0 0 1]): {K.tolist()}")
    return K


def _read_poses(path: Path, n: int) -> np.ndarray:
    text = _read_text(path, "12 numbers a line")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            rows = np.loadtxt(text.splitlines(), dtype=np.float64, ndmin=2)
    except ValueError as err:
        raise ValueError(f"{path} is malformed: expected 12 numbers a line ({err})") from None
    if rows.size == 0:
        raise ValueError(f"{path} is empty: expected one line of 12 numbers per frame ({n} frames)")
    if rows.shape[1] != 12:
        raise ValueError(f"{path} is malformed: expected 12 numbers a line, got {rows.shape[1]} a line")
    if not np.all(np.isfinite(rows)):
        bad = int(np.flatnonzero(~np.isfinite(rows).all(1))[0])
        raise ValueError(f"{path} is malformed: line {bad + 1} holds a value that is not finite "
                         f"({' '.join(f'{v:g}' for v in rows[bad])})")
    if rows.shape != (n, 12):
        raise ValueError(f"{path} must have one line of 12 numbers per frame ({n} frames), got shape {rows.shape}")
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :4] = rows.reshape(n, 3, 4)
    R = poses[:, :3, :3]
    off = np.abs(R.transpose(0, 2, 1) @ R - np.eye(3)).max(axis=(1, 2))  # 0 for a rotation (files: ~1e-9)
    bad = np.flatnonzero((off > 1e-3) | (np.linalg.det(R) < 0))
    if bad.size:
        raise ValueError(f"{path} is malformed: line {bad[0] + 1}'s 3x3 block is not a rotation "
                         f"(|R^T R - I| = {off[bad[0]]:.3g}, det {np.linalg.det(R[bad[0]]):.3g}); each line is "
                         "a camera-to-world [R | t]")
    return poses


_NUMBER = re.compile(r"[0-9]+")  # ASCII digits only (str.isdigit also takes superscripts, which int() refuses)


def _natural_key(path: Path) -> list:
    """frame_2.png before frame_10.png: the name's digit runs compared as numbers."""
    return [int(part) if i % 2 else part for i, part in enumerate(re.split(r"([0-9]+)", path.name))]


def _frame_order(folder: Path, frames: list[Path]) -> list[Path]:
    """The frames in sequence order. Frames named by number (000000.jpg, or 0.jpg ... 11.jpg unpadded)
    are ordered by their number and must not skip or repeat one, nor sit beside a frame named
    otherwise (ValueError naming the file); other names are ordered with their digit runs read as
    numbers (frame_2.png before frame_10.png)."""
    numbered = [f for f in frames if _NUMBER.fullmatch(f.stem)]
    if not numbered:
        return sorted(frames, key=_natural_key)
    if len(numbered) != len(frames):
        odd = sorted(f.name for f in frames if not _NUMBER.fullmatch(f.stem))
        raise ValueError(f"{folder}: the frames are named by number, but {odd[0]} is not"
                         + (f" (nor {len(odd) - 1} more)" if len(odd) > 1 else "")
                         + "; move other images out of the scene folder")
    frames = sorted(frames, key=lambda f: (int(f.stem), f.name))
    numbers = [int(f.stem) for f in frames]
    for a, b in zip(frames, frames[1:]):
        if int(a.stem) == int(b.stem):
            raise ValueError(f"{folder}: {a.name} and {b.name} are both frame {int(a.stem)}; keep one of them")
    if numbers[-1] - numbers[0] + 1 != len(numbers):
        present = set(numbers)
        missing = next(i for i in range(numbers[0], numbers[-1] + 1) if i not in present)
        width = len(frames[0].stem)
        raise ValueError(f"{folder}: frame {missing:0{width}d}{frames[0].suffix} is missing from the sequence "
                         f"(frames {frames[0].stem} to {frames[-1].stem}, {len(frames)} present)")
    return frames


def read_sequence(folder: str | Path) -> Sequence:
    """Read a scene folder's frame list, intrinsics and (optional) poses and depth paths.

    Raises:
        FileNotFoundError: the folder or its cam.txt is missing.
        ValueError: cam.txt or poses.txt malformed, or fewer than 3 frames.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"scene folder {folder} not found")
    K = _read_intrinsics(folder / "cam.txt")
    frames = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
    if len(frames) < 3:
        raise ValueError(f"scene folder {folder} has {len(frames)} frames (.jpg/.png); at least 3 are needed")
    frames = _frame_order(folder, frames)
    orphans = sorted({p.stem for p in folder.glob("*.npy")} - {f.stem for f in frames}, key=lambda n: _natural_key(Path(n)))
    if orphans:  # a frame gone from the middle or an end: name it, not the poses.txt line count it causes
        raise ValueError(f"scene folder {folder}: frame {orphans[0]} is missing (its depth map {orphans[0]}.npy "
                         "is there)" + (f", and {len(orphans) - 1} more" if len(orphans) > 1 else ""))
    pose_file = folder / "poses.txt"
    if not pose_file.is_file() and (pose_file.exists() or pose_file.is_symlink()):
        raise ValueError(f"{pose_file} is not a readable file (a directory or a broken link?)")
    poses = _read_poses(pose_file, len(frames)) if pose_file.is_file() else None
    depth = [f.with_suffix(".npy") for f in frames]
    have = [p.is_file() for p in depth]
    if any(have) and not all(have):  # all or none: a gap would silently drop the sequence's depth
        missing = depth[have.index(False)]
        raise ValueError(f"scene folder {folder} has depth maps for {sum(have)} of {len(depth)} frames; "
                         f"{missing.name} is missing (a .npy beside every frame, or none)")
    return Sequence(folder.name, folder, frames, K, poses, depth if all(have) else None)


def load_image(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB; ValueError naming the file if it cannot be read as an image.

    A JPEG must end with its end-of-image marker: OpenCV decodes a truncated one without an error
    (the missing rows come out grey), so the marker is checked first (:func:`_jpeg_complete`).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ValueError(f"cannot read image {path} ({err.strerror or err})") from None
    if not data:
        raise ValueError(f"cannot read image {path}: the file is empty")
    if path.suffix.lower() in (".jpg", ".jpeg") and data[:2] == b"\xff\xd8" and not _jpeg_complete(data):
        raise ValueError(f"cannot read image {path}: truncated JPEG (no end-of-image marker)")
    if data[:8] == _PNG_SIGNATURE:
        problem = _png_problem(data)
        if problem:  # found here, before libpng prints its own lines on stderr
            raise ValueError(f"cannot read image {path}: {problem}")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"cannot read image {path} (truncated or not an image)")
    return image[..., ::-1]


def _jpeg_complete(data: bytes) -> bool:
    """Whether a JPEG's bytes hold its end-of-image marker: near the end, or anywhere after the last
    start-of-scan marker (data appended after the image, as a motion photo's video is; the
    entropy-coded scan itself cannot hold the marker's bytes)."""
    if b"\xff\xd9" in data[-64:]:
        return True
    sos = data.rfind(b"\xff\xda")
    return sos > 0 and data.rfind(b"\xff\xd9") > sos


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_problem(data: bytes) -> str | None:
    """What is wrong with a PNG's chunk structure (a chunk cut short, a CRC that does not match, no
    IEND), or None. Each chunk is length (4 bytes), type (4), data, CRC-32 of type + data (4)."""
    pos = len(_PNG_SIGNATURE)
    while pos + 8 <= len(data):
        length = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8]
        end = pos + 8 + length
        if end + 4 > len(data):
            return f"truncated PNG (its {kind.decode('latin-1')!r} chunk is cut short)"
        if zlib.crc32(data[pos + 4:end]) != int.from_bytes(data[end:end + 4], "big"):
            return f"damaged PNG (the CRC of its {kind.decode('latin-1')!r} chunk does not match)"
        if kind == b"IEND":
            return None
        pos = end + 4
    return "truncated PNG (no IEND chunk)"


def load_depth(path: Path) -> np.ndarray:
    """(H, W) float32 depth in metres from a .npy file (0 = no depth)."""
    try:
        with open(path, "rb") as f:
            head = f.read(6)
    except OSError as err:
        raise ValueError(f"cannot read depth {path} ({err})") from None
    if head != b"\x93NUMPY":  # numpy would call any other file "pickled (object) data"
        what = "an empty file" if not head else f"a file that starts with {head!r}"
        raise ValueError(f"cannot read depth {path}: not a .npy array ({what})")
    try:
        depth = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
        raise ValueError(f"cannot read depth {path}: truncated or not a .npy array ({err})") from None
    if not isinstance(depth, np.ndarray) or not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"depth {path} must be a float array of metres, got {getattr(depth, 'dtype', type(depth))}"
                         " (integer millimetres or a PNG's 1/256 m units: convert to float metres)")
    if depth.ndim == 3 and depth.shape[0] == 1:
        depth = depth[0]
    if depth.ndim != 2:
        raise ValueError(f"depth {path} must be a 2-D array, got shape {depth.shape}")
    depth = depth.astype(np.float32, copy=False)
    if not np.isfinite(depth).all():
        raise ValueError(f"depth {path} contains NaN or inf (this layout marks a pixel without depth with 0)")
    if (depth < 0).any():
        raise ValueError(f"depth {path} holds negative values, down to {float(depth.min()):g} (depth is in metres, "
                         "0 where there is none)")
    return depth


def scale_intrinsics(K: np.ndarray, source: tuple[int, int], target: tuple[int, int]) -> np.ndarray:
    """K for frames resized from ``source`` (H0, W0) to ``target`` (H, W), SC-Depth's way.

    Row 0 (fx, skew, cx) is multiplied by W / W0, row 1 (fy, cy) by H / H0; a new array.
    """
    out = np.array(K, dtype=np.float64)
    out[0] *= target[1] / source[1]
    out[1] *= target[0] / source[0]
    return out


def resize_image(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H0, W0, 3) uint8 at ``size`` (H, W): area averaging when either side shrinks, else bilinear."""
    h, w = size
    if image.shape[:2] == (h, w):
        return image
    shrink = h < image.shape[0] or w < image.shape[1]
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def image_tensor(image: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
    """(H0, W0, 3) uint8 -> (3, H, W) float32 in [0, 1] at ``size``."""
    image = resize_image(image, size)
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div_(255.0)


def depth_tensor(depth: np.ndarray, size: tuple[int, int] | None) -> torch.Tensor:
    """(H0, W0) float32 -> (1, H, W) float32, nearest-neighbour resized (``size`` None: as stored).

    Each output pixel takes the stored value at its centre, ``(x + 0.5) k - 0.5`` (OpenCV's
    ``INTER_NEAREST_EXACT``), as the image's resize is centred; ``INTER_NEAREST`` takes ``floor(x k)``,
    which put the depth about half an output pixel left of and above the image at 224 -> 96."""
    if size is not None and depth.shape != tuple(size):
        depth = cv2.resize(depth, (size[1], size[0]), interpolation=cv2.INTER_NEAREST_EXACT)
    return torch.from_numpy(np.ascontiguousarray(depth))[None].float()


def _sequences(root: Path, split: str, sequences: list[str] | None, max_frames: int | None) -> list[Sequence]:
    if max_frames is not None and max_frames < 3:
        raise ValueError(f"max_frames must be >= 3 (a triplet needs t-1, t, t+1), got {max_frames}")
    names = read_split(root, split, required=True) if sequences is None else list(sequences)
    if not names:
        raise ValueError(f"no sequences chosen (an empty list was given instead of {root / (split + '.txt')})")
    if sequences is None:
        for name in names:
            if not (root / name).is_dir():
                raise ValueError(f"{root / (split + '.txt')} lists {name!r}, but {root / name} is not a folder "
                                 "(a damaged split file?)")
    seqs = [read_sequence(root / name) for name in names]
    if max_frames is None:
        return seqs
    return [Sequence(s.name, s.folder, s.frames[:max_frames], s.K, None if s.poses is None else s.poses[:max_frames],
                     None if s.depth is None else s.depth[:max_frames]) for s in seqs]


class TripletDataset(Dataset):
    """Training triplets (t-1, t, t+1) of SC-Depth over a prepared folder.

    Args:
        root: the dataset folder (split files and scene folders).
        split: "train", "val" or "test": which ``<split>.txt`` lists the scenes.
        size: (H, W) of the returned images, multiples of 32.
        sequences: scene names to use instead of the split file.
        max_frames: keep only the first N (>= 3) frames of every scene.
        with_depth: return ground-truth depth for scenes that have it.

    Items (dict):
        ``"image"``: (3, H, W) float32 in [0, 1], frame t.
        ``"ref_images"``: (2, 3, H, W) float32, frames t-1 and t+1.
        ``"intrinsics"``: (3, 3) float32, K scaled to ``size`` (see the module docstring).
        ``"depth"``: (1, H, W) float32 metres, 0 = invalid (only with ``with_depth`` and when the
        scene has depth).
        ``"index"``: int, the item's index.
    """

    def __init__(self, root: str | Path, split: str = "train", size: tuple[int, int] = (128, 416),
                 sequences: list[str] | None = None, max_frames: int | None = None, with_depth: bool = False) -> None:
        self.size = check_size(size)
        self.root = Path(root)
        self.sequences = _sequences(self.root, split, sequences, max_frames)
        self.with_depth = with_depth
        self.samples = [(i, t) for i, s in enumerate(self.sequences) for t in range(1, len(s) - 1)]

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict:
        i, t = self.samples[index]
        seq = self.sequences[i]
        images = [load_image(seq.frames[k]) for k in (t - 1, t, t + 1)]
        for k, image in zip((t - 1, t, t + 1), images):
            check_frame_size(seq, seq.frames[k], image)
        item = {
            "image": image_tensor(images[1], self.size),
            "ref_images": torch.stack([image_tensor(images[0], self.size), image_tensor(images[2], self.size)]),
            "intrinsics": torch.from_numpy(scale_intrinsics(seq.K, images[1].shape[:2], self.size)).float(),
            "index": int(index),
        }
        if self.with_depth and seq.depth is not None:
            item["depth"] = depth_tensor(load_depth(seq.depth[t]), self.size)
        return item


@functools.lru_cache(maxsize=256)
def _image_size(path: Path, mtime_ns: int, nbytes: int) -> tuple[int, int]:
    return load_image(path).shape[:2]  # decoded once per file version (the key holds its mtime and size)


def stored_frame_size(seq: Sequence) -> tuple[int, int]:
    """(H, W) of a sequence's first frame: the size its ``cam.txt`` describes."""
    st = seq.frames[0].stat()
    return _image_size(seq.frames[0], st.st_mtime_ns, st.st_size)


def check_frame_size(seq: Sequence, path: Path, image: np.ndarray) -> None:
    """ValueError naming a frame whose size differs from the sequence's first frame: cam.txt holds one
    K for the stored size, so a frame of another size would be given a wrongly scaled K."""
    h, w = stored_frame_size(seq)
    if image.shape[:2] != (h, w):
        raise ValueError(f"image {path} is {image.shape[0]}x{image.shape[1]}, but the sequence's first frame "
                         f"{seq.frames[0].name} is {h}x{w}: a sequence's frames share one size and one cam.txt, "
                         "so one of the two is wrong")


def _common_depth_shape(paths: list[Path]) -> tuple[int, int]:
    """The (H, W) most of the depth maps have (ties: the earliest), from the .npy headers alone; a map
    whose header cannot be read is left to :func:`load_depth`, which names it when it is loaded."""
    shapes: dict[tuple[int, int], int] = {}
    for p in paths:
        try:
            shape = np.load(p, mmap_mode="r", allow_pickle=False).shape
        except (OSError, ValueError, EOFError):
            continue
        shape = shape[1:] if len(shape) == 3 and shape[0] == 1 else shape
        if len(shape) == 2:
            shapes[shape] = shapes.get(shape, 0) + 1
    if not shapes:
        return load_depth(paths[0]).shape  # raises, naming the file
    return max(shapes, key=shapes.get)  # dicts keep insertion order: ties go to the earliest


class FrameDataset(Dataset):
    """Single frames of one scene, in order (for depth evaluation and for chaining visual odometry).

    Args:
        source: a scene folder or a ``Sequence``.
        size: (H, W) of the returned images, multiples of 32.
        native_depth: return depth at its stored size (SC-Depth evaluates there) instead of ``size``.

    Items (dict): ``"image"`` (3, H, W) float32 in [0, 1]; ``"intrinsics"`` (3, 3) float32 scaled
    to ``size``; ``"index"`` int; ``"depth"`` (1, H, W) float32 metres, 0 = invalid, when the scene
    has depth; ``"pose"`` (4, 4) float32 camera-to-world, when it has poses.
    """

    def __init__(self, source: str | Path | Sequence, size: tuple[int, int] = (128, 416),
                 native_depth: bool = False) -> None:
        self.size = check_size(size)
        self.sequence = source if isinstance(source, Sequence) else read_sequence(source)
        self.native_depth = native_depth
        self._depth_shape = None  # the sequence's depth-map size (batches stack them): that of most maps
        if self.sequence.depth is not None:  # a map of another size is named, also where it is resized
            self._depth_shape = dh, dw = _common_depth_shape(self.sequence.depth)
            fh, fw = stored_frame_size(self.sequence)
            if abs(dh * fw - dw * fh) > 0.1 * dw * fh:  # another shape, not another resolution (KITTI 1.9%, NYU 6.3%)
                raise ValueError(f"scene folder {self.sequence.folder}: its depth maps are {dh}x{dw}, a shape its "
                                 f"{fh}x{fw} frames do not have (transposed? depth maps may be stored at another "
                                 "resolution, not another aspect ratio)")

    def __len__(self) -> int:
        return len(self.sequence)

    def __getitem__(self, index: int) -> dict:
        seq = self.sequence
        image = load_image(seq.frames[index])
        check_frame_size(seq, seq.frames[index], image)
        item = {
            "image": image_tensor(image, self.size),
            "intrinsics": torch.from_numpy(scale_intrinsics(seq.K, image.shape[:2], self.size)).float(),
            "index": int(index),
        }
        if seq.depth is not None:
            depth = load_depth(seq.depth[index])
            if self._depth_shape is not None and depth.shape != self._depth_shape:
                raise ValueError(f"depth {seq.depth[index]} is {depth.shape[0]}x{depth.shape[1]}, but the sequence's "
                                 f"other maps are {self._depth_shape[0]}x{self._depth_shape[1]}")
            item["depth"] = depth_tensor(depth, None if self.native_depth else self.size)
        if seq.poses is not None:
            item["pose"] = torch.from_numpy(seq.poses[index]).float()
        return item


def validation_frames(root: str | Path, size: tuple[int, int], count: int) -> Dataset | None:
    """At most ``count`` frames, evenly spaced, of the ``val`` sequences that have depth; None if there are none."""
    try:
        names = read_split(root, "val")
    except FileNotFoundError:
        return None
    sets = [FrameDataset(Path(root) / n, size=size) for n in names]
    sets = [s for s in sets if s.sequence.depth is not None]
    if not sets:
        return None
    frames = torch.utils.data.ConcatDataset(sets)
    keep = np.linspace(0, len(frames) - 1, min(count, len(frames))).round().astype(int)
    return torch.utils.data.Subset(frames, sorted(set(keep.tolist())))
