"""The reader of SC-Depth's prepared layout, on a hand-made KITTI-shaped folder and on the world."""
from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from integrations.world import layout as data

KITTI_SCENES = ["2011_09_26_drive_0001_sync_02", "2011_09_26_drive_0001_sync_03"]
KITTI_SHAPE = (96, 320)  # stored frame size of the hand-made folder
KITTI_K = np.array([[241.67, 0.0, 204.17], [0.0, 246.28, 59.0], [0.0, 0.0, 1.0]])


def frame_value(scene: int, k: int) -> int:
    return 30 + 50 * k + 10 * scene


@pytest.fixture(scope="session")
def kitti(tmp_path_factory) -> Path:
    """Like SC-Depth's KITTI preparation: scene folders of 10-digit jpgs with cam.txt, train/val lists."""
    root = tmp_path_factory.mktemp("kitti_256")
    rng = np.random.default_rng(0)
    for s, name in enumerate(KITTI_SCENES):
        folder = root / name
        folder.mkdir()
        for k in range(4):  # each frame is a noisy flat grey whose level encodes (scene, frame)
            level = frame_value(s, k) + rng.integers(-3, 4, KITTI_SHAPE + (3,))
            cv2.imwrite(str(folder / f"{k:010d}.jpg"), np.clip(level, 0, 255).astype(np.uint8))
        np.savetxt(folder / "cam.txt", KITTI_K)
    (root / "train.txt").write_text(KITTI_SCENES[0] + "\n")
    (root / "val.txt").write_text(KITTI_SCENES[1] + "\n\n")
    return root


@pytest.fixture
def synth(tiny_world: Path) -> Path:
    return tiny_world  # tests/conftest.py: 3 sequences of 12 frames at 64x224


def test_read_split_and_sequence_on_kitti_layout(kitti: Path) -> None:
    assert data.read_split(kitti, "train") == KITTI_SCENES[:1]
    assert data.read_split(kitti, "val") == KITTI_SCENES[1:]
    seq = data.read_sequence(kitti / KITTI_SCENES[0])
    assert seq.name == KITTI_SCENES[0] and len(seq) == 4
    assert [p.name for p in seq.frames] == [f"{k:010d}.jpg" for k in range(4)]
    assert seq.K.dtype == np.float64 and np.allclose(seq.K, KITTI_K)
    assert seq.poses is None and seq.depth is None


def test_triplets_on_kitti_layout(kitti: Path) -> None:
    ds = data.TripletDataset(kitti, "train", size=(64, 224), with_depth=True)
    assert len(ds) == 2  # t = 1, 2 of 4 frames
    item = ds[1]
    assert set(item) == {"image", "ref_images", "intrinsics", "index"}  # no depth in this folder
    assert item["image"].shape == (3, 64, 224) and item["image"].dtype == torch.float32
    assert item["ref_images"].shape == (2, 3, 64, 224) and item["index"] == 1
    assert 0 <= item["image"].min() and item["image"].max() <= 1
    for tensor, k in [(item["ref_images"][0], 1), (item["image"], 2), (item["ref_images"][1], 3)]:
        assert tensor.mean().item() * 255 == pytest.approx(frame_value(0, k), abs=2)
    K = item["intrinsics"].numpy()
    assert K.dtype == np.float32
    assert np.allclose(K[0], KITTI_K[0] * 224 / 320) and np.allclose(K[1], KITTI_K[1] * 64 / 96) and K[2, 2] == 1
    val = data.TripletDataset(kitti, "val", size=(96, 320))
    assert val[0]["image"].mean().item() * 255 == pytest.approx(frame_value(1, 1), abs=2)
    assert np.allclose(val[0]["intrinsics"].numpy(), KITTI_K.astype(np.float32))  # no resize, K unchanged
    both = data.TripletDataset(kitti, size=(64, 224), sequences=KITTI_SCENES, max_frames=3)
    assert len(both) == 2 and both[1]["image"].mean().item() * 255 == pytest.approx(frame_value(1, 1), abs=2)
    batch = next(iter(DataLoader(ds, batch_size=2)))
    assert batch["ref_images"].shape == (2, 2, 3, 64, 224) and batch["intrinsics"].shape == (2, 3, 3)


def test_reader_on_the_synthetic_world(synth: Path) -> None:
    seq = data.read_sequence(synth / "seq_00")
    assert len(seq) == 12 and seq.poses.shape == (12, 4, 4) and len(seq.depth) == 12
    assert np.allclose(seq.poses[0], np.eye(4), atol=1e-9)
    ds = data.TripletDataset(synth, "train", size=(64, 224), with_depth=True)
    assert len(ds) == 10
    item = ds[0]
    assert item["depth"].shape == (1, 64, 224)
    assert torch.equal(item["depth"][0], torch.from_numpy(np.load(synth / "seq_00" / "000001.npy")))
    half = data.TripletDataset(synth, "train", size=(32, 128), with_depth=True, max_frames=4)
    assert len(half) == 2
    depth = half[0]["depth"][0].numpy()
    full = np.load(synth / "seq_00" / "000001.npy")
    assert np.isin(depth, full).all()  # nearest neighbour: only stored depths, never blends
    assert np.allclose(half[0]["intrinsics"].numpy()[:2], (seq.K[:2] * [[128 / 224], [32 / 64]]).astype(np.float32))
    frames = data.FrameDataset(synth / "seq_00", size=(64, 224))
    assert len(frames) == 12
    f = frames[4]
    assert f["image"].shape == (3, 64, 224) and f["depth"].shape == (1, 64, 224) and f["index"] == 4
    assert torch.allclose(f["pose"], torch.from_numpy(seq.poses[4]).float())
    native = data.FrameDataset(seq, size=(32, 128), native_depth=True)[0]
    assert native["image"].shape == (3, 32, 128) and native["depth"].shape == (1, 64, 224)


def test_size_and_max_frames_are_checked(kitti: Path) -> None:
    with pytest.raises(ValueError, match="size"):
        data.TripletDataset(kitti, size=(100, 224))
    with pytest.raises(ValueError, match="size"):
        data.FrameDataset(kitti / KITTI_SCENES[0], size=(64, 200))
    with pytest.raises(ValueError, match="max_frames"):
        data.TripletDataset(kitti, size=(64, 224), max_frames=2)


def test_reader_errors_name_the_culprit(kitti: Path, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="test.txt"):
        data.read_split(kitti, "test")
    with pytest.raises(FileNotFoundError, match="nowhere"):
        data.read_sequence(tmp_path / "nowhere")
    scene = tmp_path / "scene"
    scene.mkdir()
    for k in range(2):
        cv2.imwrite(str(scene / f"{k:010d}.jpg"), np.zeros((32, 32, 3), np.uint8))
    with pytest.raises(FileNotFoundError, match="cam.txt"):
        data.read_sequence(scene)
    (scene / "cam.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="cam.txt"):
        data.read_sequence(scene)
    (scene / "cam.txt").write_text("100 0 16\n0 100 16\nzero 0 1\n")
    with pytest.raises(ValueError, match="cam.txt"):
        data.read_sequence(scene)
    np.savetxt(scene / "cam.txt", KITTI_K)
    with pytest.raises(ValueError, match="2 frames"):
        data.read_sequence(scene)
    (scene / f"{2:010d}.jpg").write_bytes(b"not a jpeg at all")
    seq = data.read_sequence(scene)  # listing is fine; the broken frame fails when loaded
    with pytest.raises(ValueError, match=f"{2:010d}.jpg"):
        data.FrameDataset(seq, size=(32, 32))[2]
    (scene / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(ValueError, match="poses.txt"):
        data.read_sequence(scene)
    (scene / "poses.txt").unlink()
    (tmp_path / "train.txt").write_text("scene\nmissing_scene\n")
    with pytest.raises(ValueError, match="train.txt lists .missing_scene."):
        data.TripletDataset(tmp_path, size=(32, 32))


def test_a_pose_that_is_not_a_rotation_is_named_by_its_line(tiny_world, tmp_path):
    import shutil

    from integrations.world.layout import read_sequence

    seq = Path(shutil.copytree(tiny_world / "seq_00", tmp_path / "seq"))
    lines = (seq / "poses.txt").read_text().splitlines()
    values = [float(v) for v in lines[2].split()]
    values[0] *= 2.0  # R's first entry doubled: no longer a rotation (was accepted: t_rel 5457 %)
    lines[2] = " ".join(f"{v:.9g}" for v in values)
    (seq / "poses.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"poses\.txt is malformed: line 3's 3x3 block is not a rotation"):
        read_sequence(seq)


def test_a_resized_depth_map_is_centred_like_the_image():
    """Each resized depth pixel is the stored value nearest to its centre (a review: INTER_NEAREST took
    floor(x k), about half an output pixel left of the image at 224 -> 96); zeros stay zeros."""
    import numpy as np

    cols = np.tile(np.arange(1, 225, dtype=np.float32), (64, 1))  # each pixel holds its column + 1
    out = data.depth_tensor(cols, (64, 96))[0].numpy()
    centre = (np.arange(96) + 0.5) * 224 / 96 - 0.5  # the source column at each output pixel's centre
    assert np.abs(out[0] - 1 - centre).max() <= 0.5 + 1e-6
    sparse = np.zeros((64, 224), np.float32)
    sparse[::7, ::5] = 3.0
    assert set(np.unique(data.depth_tensor(sparse, (32, 96)).numpy())) <= {0.0, 3.0}


def test_unpadded_frame_numbers_are_read_in_number_order(tmp_path: Path) -> None:
    """0.jpg ... 11.jpg: as text 10 and 11 would come after 1 (and the numbering check raised a bare
    StopIteration); a number given twice (000003.jpg beside 000003.png) is named."""
    scene = tmp_path / "scene"
    scene.mkdir()
    np.savetxt(scene / "cam.txt", KITTI_K)
    for k in range(12):
        cv2.imwrite(str(scene / f"{k}.png"), np.full((8, 8, 3), k, np.uint8))
    seq = data.read_sequence(scene)
    assert [p.name for p in seq.frames] == [f"{k}.png" for k in range(12)]
    (scene / "3.jpg").write_bytes((scene / "3.png").read_bytes())
    with pytest.raises(ValueError, match=r"3\.jpg and 3\.png are both frame 3"):
        data.read_sequence(scene)
    (scene / "3.jpg").unlink()
    (scene / "cover.png").write_bytes((scene / "3.png").read_bytes())  # text order came back beside it
    with pytest.raises(ValueError, match=r"named by number, but cover\.png is not"):
        data.read_sequence(scene)
    (scene / "cover.png").unlink()
    (scene / "7.png").unlink()
    with pytest.raises(ValueError, match=r"frame 7\.png is missing"):
        data.read_sequence(scene)


def test_named_frames_are_ordered_by_the_numbers_in_their_names(tmp_path: Path) -> None:
    scene = tmp_path / "scene"
    scene.mkdir()
    np.savetxt(scene / "cam.txt", KITTI_K)
    for k in (1, 2, 10, 11):
        cv2.imwrite(str(scene / f"frame_{k}.png"), np.zeros((8, 8, 3), np.uint8))
    cv2.imwrite(str(scene / "frame_\u00b2.png"), np.zeros((8, 8, 3), np.uint8))  # a superscript: not a number
    names = [p.name for p in data.read_sequence(scene).frames]
    assert names == ["frame_1.png", "frame_2.png", "frame_10.png", "frame_11.png", "frame_\u00b2.png"]


def test_frame_items_are_their_own_frame_with_k_at_the_output_size(tiny_world: Path) -> None:
    """FrameDataset (evaluation, VO) was checked for shapes and the pose only: an unscaled K or the
    depth of the previous frame passed."""
    seq = data.read_sequence(tiny_world / "seq_00")
    frames = data.FrameDataset(seq, size=(32, 128))
    for k in (0, 5, 11):
        item = frames[k]
        assert np.allclose(item["intrinsics"].numpy(), data.scale_intrinsics(seq.K, (64, 224), (32, 128)))
        assert torch.equal(item["depth"][0], data.depth_tensor(np.load(seq.depth[k]), (32, 128))[0])
        image = data.image_tensor(cv2.imread(str(seq.frames[k]))[..., ::-1], (32, 128))
        assert torch.equal(item["image"], image)
    native = data.FrameDataset(seq, size=(32, 128), native_depth=True)[7]
    assert torch.equal(native["depth"][0], torch.from_numpy(np.load(seq.depth[7])))


def test_images_come_out_rgb(tmp_path: Path) -> None:
    scene = tmp_path / "scene"
    scene.mkdir()
    np.savetxt(scene / "cam.txt", np.array([[40.0, 0, 16], [0, 40, 16], [0, 0, 1]]))
    for k in range(3):
        cv2.imwrite(str(scene / f"{k}.png"), np.full((32, 32, 3), (0, 0, 255), np.uint8))  # BGR red
    assert data.load_image(scene / "0.png")[0, 0].tolist() == [255, 0, 0]
    image = data.FrameDataset(scene, size=(32, 32))[1]["image"]
    assert image[0].min() == 1 and image[1:].max() == 0


def test_a_mirrored_pose_is_not_a_rotation(tiny_world: Path, tmp_path: Path) -> None:
    """R^T R = I holds for a reflection too; its determinant is -1 (a flipped axis in a pose export)."""
    seq = Path(shutil.copytree(tiny_world / "seq_00", tmp_path / "seq"))
    rows = np.loadtxt(seq / "poses.txt")
    rows[4, [1, 5, 9]] *= -1  # the second column of R negated
    np.savetxt(seq / "poses.txt", rows, fmt="%.12e")
    with pytest.raises(ValueError, match=r"line 5's 3x3 block is not a rotation .*det -1"):
        data.read_sequence(seq)
