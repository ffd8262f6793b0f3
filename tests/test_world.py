"""The synthetic driving world: layout on disk, determinism, exact geometry, bad input, speed."""
from __future__ import annotations

import dataclasses
import json
import time
import types
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import TINY_WORLD

from integrations.world import build as world_build
from integrations.world import dataset as world
from integrations.world import render as world_render
from integrations.world import scene as world_scene

SMALL = TINY_WORLD["size"]
N = TINY_WORLD["frames"]


def files_of(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture
def world3(tiny_world: Path) -> Path:
    """The shared tiny world (tests/conftest.py): 3 sequences (train, val, test) of 12 frames."""
    return tiny_world


@pytest.fixture(scope="session")
def static_world(tmp_path_factory) -> Path:
    """One sequence of 8 frames at 128x416 without moving objects: the geometry checks reproject
    pixels between frames and need a fully static scene at a size where sub-pixel errors show."""
    return world.render_world(tmp_path_factory.mktemp("ws") / "world", sequences=1, frames=8, size=(128, 416),
                              seed=3, moving_objects=0, progress=False)


# --------------------------------------------------------------------------- layout on disk


def test_every_file_exists_and_parses(world3: Path) -> None:
    names = ["seq_00", "seq_01", "seq_02"]
    assert sorted(p.name for p in world3.iterdir()) == names + ["test.txt", "train.txt", "val.txt", "world.json"]
    for name in names:
        seq = world3 / name
        jpgs, npys = sorted(seq.glob("*.jpg")), sorted(seq.glob("*.npy"))
        assert [p.stem for p in jpgs] == [f"{i:06d}" for i in range(N)] == [p.stem for p in npys]
        for jpg, npy in zip(jpgs, npys):
            image = cv2.imread(str(jpg))
            depth = np.load(npy)
            assert image.shape == SMALL + (3,) and depth.shape == SMALL and depth.dtype == np.float32
            assert np.all(np.isfinite(depth)) and depth.min() >= 0 and (depth > 0).mean() > 0.5
        K = np.loadtxt(seq / "cam.txt")
        assert K.shape == (3, 3) and np.allclose(K[2], [0, 0, 1])
        assert K[0, 0] == pytest.approx(0.58 * SMALL[1], rel=0.02) and K[0, 2] == pytest.approx(SMALL[1] / 2, rel=0.05)
        assert K[1, 2] == pytest.approx(SMALL[0] / 2, rel=0.1)
        rows = np.loadtxt(seq / "poses.txt")
        assert rows.shape == (N, 12)
        poses = rows.reshape(N, 3, 4)
        assert np.allclose(poses[0], np.eye(4)[:3], atol=1e-9)  # KITTI: the first pose is the identity
        for P in poses:
            assert np.allclose(P[:, :3] @ P[:, :3].T, np.eye(3), atol=1e-9)
        steps = np.linalg.norm(np.diff(poses[:, :, 3], axis=0), axis=1)
        assert np.all((steps > 0.75) & (steps < 1.25)), steps
    assert (world3 / "train.txt").read_text() == "seq_00\n"
    assert (world3 / "val.txt").read_text() == "seq_01\n"
    assert (world3 / "test.txt").read_text() == "seq_02\n"
    meta = json.loads((world3 / "world.json").read_text())
    assert meta["args"] == {**TINY_WORLD, "size": list(SMALL)}
    assert meta["sequences"]["seq_02"]["entropy"] == [TINY_WORLD["seed"], 2]


def test_split_rule() -> None:
    assert world.split_names(["a"]) == {"train": ["a"], "val": ["a"], "test": ["a"]}
    assert world.split_names(["a", "b"]) == {"train": ["a"], "val": ["a"], "test": ["b"]}
    assert world.split_names(["a", "b", "c", "d"]) == {"train": ["a", "b"], "val": ["c"], "test": ["d"]}


def test_sequences_have_their_own_layout(world3: Path) -> None:
    depth = [np.load(world3 / f"seq_0{i}" / "000003.npy") for i in range(3)]
    poses = [np.loadtxt(world3 / f"seq_0{i}" / "poses.txt") for i in range(3)]
    for i in range(2):  # the test sequence differs from the training ones
        assert np.mean(np.abs(depth[2] - depth[i]) > 0.5) > 0.2
        assert not np.allclose(poses[2], poses[i])


def test_deterministic_and_seed_dependent(tmp_path: Path) -> None:
    args = dict(sequences=2, frames=4, size=SMALL, moving_objects=1, progress=False)
    a = files_of(world.render_world(tmp_path / "a", seed=7, workers=1, **args))
    b = files_of(world.render_world(tmp_path / "b", seed=7, workers=2, **args))  # in two child processes
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)
    c = files_of(world.render_world(tmp_path / "c", seed=8, **dict(args, sequences=1)))
    for name in ("seq_00/000000.jpg", "seq_00/000002.npy", "seq_00/poses.txt"):
        assert c[name] != a[name]


# --------------------------------------------------------------------------- exact geometry


def warp_error(world_dir: Path, t: int, T: np.ndarray | None = None) -> tuple[float, float, int]:
    """Mean |I_t - warp(I_{t+1})| on static visible pixels, with the GT pose (or ``T``)."""
    seq = world_dir / "seq_00"
    img = [cv2.imread(str(seq / f"{k:06d}.jpg"))[..., ::-1].astype(np.float32) / 255 for k in (t, t + 1)]
    depth = [np.load(seq / f"{k:06d}.npy") for k in (t, t + 1)]
    K = np.loadtxt(seq / "cam.txt")
    P = np.tile(np.eye(4), (2, 1, 1))
    P[:, :3] = np.loadtxt(seq / "poses.txt").reshape(-1, 3, 4)[[t, t + 1]]
    T_gt = np.linalg.inv(P[1]) @ P[0]  # camera t -> camera t+1

    def project(T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h, w = depth[0].shape
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        X = (np.linalg.inv(K) @ np.stack([u, v, np.ones_like(u)]).reshape(3, -1)) * depth[0].reshape(1, -1)
        Xp = T[:3, :3] @ X + T[:3, 3:]
        p = K @ Xp
        z = p[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return (p[0] / z).reshape(h, w), (p[1] / z).reshape(h, w), z.reshape(h, w)

    up, vp, zp = project(T_gt)
    h, w = depth[0].shape
    inside = (depth[0] > 0) & (zp > 0.5) & (up > 1) & (up < w - 2) & (vp > 1) & (vp < h - 2)
    ui, vi = np.clip(np.round(up), 0, w - 1).astype(int), np.clip(np.round(vp), 0, h - 1).astype(int)
    visible = inside & (np.abs(depth[1][vi, ui] - zp) < 0.03 * zp)  # not occluded in frame t+1
    if T is not None:
        up, vp, _ = project(T)
    warped = cv2.remap(img[1], up.astype(np.float32), vp.astype(np.float32), cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE)
    err = np.abs(warped - img[0]).mean(axis=2)[visible]
    return float(err.mean()), float(np.median(err)), int(visible.sum())


def test_photometric_reprojection_with_ground_truth(static_world: Path) -> None:
    for t in (0, 3, 6):
        mean, median, n = warp_error(static_world, t)
        assert n > 0.6 * 128 * 416, n
        assert mean < 0.03 and median < 0.02, (t, mean, median)
        wrong_identity, _, _ = warp_error(static_world, t, np.eye(4))
        shifted = np.eye(4)
        shifted[0, 3] = 1.0  # the right motion, but 1 m off sideways
        P = np.loadtxt(static_world / "seq_00" / "poses.txt").reshape(-1, 3, 4)
        T = np.linalg.inv(np.vstack([P[t + 1], [0, 0, 0, 1]])) @ np.vstack([P[t], [0, 0, 0, 1]])
        wrong_shift, _, _ = warp_error(static_world, t, shifted @ T)
        assert wrong_identity > 3 * mean and wrong_shift > 3 * mean, (mean, wrong_identity, wrong_shift)


def test_sky_has_no_depth_and_road_depth_matches_camera_height(static_world: Path) -> None:
    K = np.loadtxt(static_world / "seq_00" / "cam.txt")
    h, w = 128, 416
    sky_seen = 0
    for k in range(8):
        depth = np.load(static_world / "seq_00" / f"{k:06d}.npy")
        image = cv2.imread(str(static_world / "seq_00" / f"{k:06d}.jpg"))[..., ::-1].astype(float)
        rows = np.nonzero((depth == 0).any(axis=1))[0]
        assert rows.size == 0 or rows.max() < K[1, 2] + 5  # nothing at infinity below the horizon
        sky = depth == 0
        sky_seen += sky.sum()
        if sky.sum() > 50:  # the sky is bright and blue-ish
            assert image[sky].mean() > image[~sky].mean() and image[sky][:, 2].mean() > image[sky][:, 0].mean()
        v = h - 1
        expected = K[1, 1] * world_scene.CAMERA_HEIGHT / (v - K[1, 2])
        road = np.median(depth[v, w // 2 - 8:w // 2 + 8])
        assert road == pytest.approx(expected, rel=0.06), (k, road, expected)
    assert sky_seen > 0


def test_moving_cars_are_in_the_depth_and_break_the_static_assumption() -> None:
    scene = world_build.build_scene([0, 0], 4, moving_objects=2)
    K = world_render.kitti_intrinsics(*SMALL)
    renderer = world_render.FrameRenderer(scene, K, SMALL)
    (img0, d0, moving), (img1, _, _) = renderer.render(0), renderer.render(1)
    assert moving.sum() > 20 and np.all(d0[moving] > 5)
    T = np.linalg.inv(scene.poses[1]) @ scene.poses[0]
    v, u = np.mgrid[0:SMALL[0], 0:SMALL[1]].astype(np.float64)
    X = np.linalg.inv(K) @ np.stack([u, v, np.ones_like(u)]).reshape(3, -1) * d0.reshape(1, -1)
    p = K @ (T[:3, :3] @ X + T[:3, 3:])
    with np.errstate(divide="ignore", invalid="ignore"):
        up, vp = (p[0] / p[2]).reshape(SMALL).astype(np.float32), (p[1] / p[2]).reshape(SMALL).astype(np.float32)
    warped = cv2.remap(img1.astype(np.float32), up, vp, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    err = np.abs(warped - img0).mean(axis=2) / 255
    static = (d0 > 0) & ~moving & (up > 1) & (up < SMALL[1] - 2) & (vp > 1) & (vp < SMALL[0] - 2)
    assert err[moving].mean() > 2 * np.median(err[static])


def test_cars_of_one_lane_never_drive_through_each_other() -> None:
    """With 3 or more moving cars, a lane holds several: their speeds were drawn independently, so a
    car could catch up the one ahead (4 cars, 120 frames: 93 of 200 seeds before)."""
    t = np.arange(300)
    for seed in range(100):
        cars = world_scene.moving_cars(np.random.default_rng(seed), 6)
        for a, b in zip(cars, cars[2:]):  # the previous car of b's lane is a
            assert a.lane == b.lane
            gap = (b.s0 + b.speed * t) - (a.s0 + a.speed * t)
            assert gap.min() > 10.0 - 1e-9, (seed, a, b)


# --------------------------------------------------------------------------- bad input


def assert_nothing_written(parent: Path, before: set[str]) -> None:
    assert {p.name for p in parent.iterdir()} == before


@pytest.mark.parametrize("extra, words", [
    (["--size", "100x416"], "multiples of 32"),
    (["--size", "128"], "HxW"),
    (["--frames", "2"], "frames must be >= 3"),
    (["--sequences", "0"], "sequences"),
    (["--moving-objects", "-1"], "moving_objects"),
    (["--no-such-flag"], "unrecognized arguments"),
])
def test_bad_arguments_exit_2_and_write_nothing(tmp_path: Path, capsys, extra: list[str], words: str) -> None:
    with pytest.raises(SystemExit) as exc:
        world.main(["--out", str(tmp_path / "out"), "--no-progress", *extra])
    assert exc.value.code == 2
    assert words in capsys.readouterr().err
    assert_nothing_written(tmp_path, set())


def test_existing_non_empty_out_is_refused(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(SystemExit) as exc:
        world.main(["--out", str(out), "--frames", "3", "--sequences", "1", "--no-progress"])
    assert exc.value.code == 2 and "not an empty folder" in capsys.readouterr().err
    assert_nothing_written(tmp_path, {"out"})
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    with pytest.raises(ValueError, match="not an empty folder"):
        world.render_world(out, sequences=1, frames=3, size=SMALL)
    with pytest.raises(ValueError, match=r"whole pixels, got \(128.9, 416\)"):  # was truncated to 128
        world.render_world(tmp_path / "new", sequences=1, frames=3, size=(128.9, 416))
    assert not (tmp_path / "new").exists()


def test_failure_mid_render_leaves_nothing(tmp_path: Path, monkeypatch) -> None:
    real = world.render_sequence
    calls = []

    def failing(folder, *args, **kwargs):
        calls.append(folder)
        if len(calls) == 2:
            raise RuntimeError("disk on fire")
        return real(folder, *args, **kwargs)

    monkeypatch.setattr(world, "render_sequence", failing)
    with pytest.raises(RuntimeError, match="disk on fire"):
        world.render_world(tmp_path / "out", sequences=2, frames=3, size=SMALL, progress=False, workers=1)
    assert_nothing_written(tmp_path, set())


def test_failing_worker_process_is_reported(tmp_path: Path) -> None:
    (tmp_path / "seq_00").mkdir()  # the worker's mkdir fails
    with pytest.raises(RuntimeError, match="FileExistsError"):
        world._render_parallel([("seq_00", [0, 0]), ("seq_01", [0, 1])], tmp_path, 3, SMALL, 0, 2,
                               bar=types.SimpleNamespace(update=lambda n: None))


def test_cli_through_the_dispatcher(tmp_path: Path) -> None:
    from integrations.sc_depth.__main__ import main

    (tmp_path / "w").mkdir()  # an existing empty folder is fine
    assert main(["synth", "--out", str(tmp_path / "w"), "--sequences", "1", "--frames", "3",
                 "--size", "64x224", "--no-progress"]) == 0
    assert len(list((tmp_path / "w" / "seq_00").glob("*.jpg"))) == 3


def test_usage_names_the_command_it_was_called_as(capsys) -> None:
    from integrations.sc_depth.__main__ import main

    for run, prog in ((lambda a: main(["synth", *a]), "python -m integrations.sc_depth synth"),
                      (world.main, "python -m integrations.world")):
        with pytest.raises(SystemExit):
            run(["--help"])
        assert capsys.readouterr().out.startswith(f"usage: {prog} [-h] --out DIR")


# --------------------------------------------------------------------------- speed


@pytest.mark.slow
def test_render_speed_2x60_at_128x416(tmp_path: Path) -> None:
    start, cpu = time.perf_counter(), _cpu_seconds()
    world.render_world(tmp_path / "w", sequences=2, frames=60, size=(128, 416), progress=False)
    seconds = time.perf_counter() - start
    print(f"\n2 sequences x 60 frames at 128x416: {seconds:.1f} s wall, {_cpu_seconds() - cpu:.1f} s CPU")
    assert seconds < 30.0


def _cpu_seconds() -> float:
    """CPU time of this process and its finished children (the render workers)."""
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def test_cam_txt_is_kittis_k_scaled_row_by_row(tiny_world):
    """fy and cy were never checked (fy scaled by W / 1242 instead of H / 375 passed every test)."""
    h, w = SMALL
    K = np.loadtxt(tiny_world / "seq_00" / "cam.txt")
    expected = np.array([[721.5377 * w / 1242, 0, 609.5593 * w / 1242],
                         [0, 721.5377 * h / 375, 172.854 * h / 375], [0, 0, 1]])
    np.testing.assert_allclose(K, expected, rtol=1e-9)


def test_rays_pass_through_the_pixel_centres_and_the_quarter_samples():
    K = world_render.kitti_intrinsics(*SMALL)
    Kinv = np.linalg.inv(K)
    for ss, offsets in ((1, [0.0]), (2, [-0.25, 0.25])):
        grid = world_render.ray_grid(K, *SMALL, ss)
        for v, u in ((0, 0), (SMALL[0] - 1, SMALL[1] - 1), (17, 101)):
            for a, dv in enumerate(offsets):
                for b, du in enumerate(offsets):
                    expected = Kinv @ [u + du, v + dv, 1.0]
                    np.testing.assert_allclose(grid[v * ss + a, u * ss + b], expected, rtol=0, atol=1e-6)


def test_ground_depth_is_camera_z_at_every_pixel_centre():
    """Depth on the road equals the exact ray-plane depth z = -o_y / (R K^-1 [u v 1])_y everywhere,
    across the whole width (the old check looked at 16 centre columns with 6 %: ray length passed)."""
    scene = world_build.build_scene([0, 0], 3, moving_objects=0)
    K = world_render.kitti_intrinsics(*SMALL)
    _, depth, _ = world_render.FrameRenderer(scene, K, SMALL).render(1)
    R, o = scene.poses[1][:3, :3], scene.poses[1][:3, 3]
    v, u = np.mgrid[0:SMALL[0], 0:SMALL[1]].astype(np.float64)
    d = np.einsum("ij,hwj->hwi", R @ np.linalg.inv(K), np.stack([u, v, np.ones_like(u)], -1))
    with np.errstate(divide="ignore"):
        z = np.where(d[..., 1] > 0, -o[1] / d[..., 1], np.inf)
    road = np.isclose(depth, z, rtol=1e-4)
    bottom = slice(SMALL[0] * 3 // 4, None)
    assert road[bottom].mean() > 0.5  # most of the bottom quarter is road, at its exact depth
    far = np.abs(u - K[0, 2]) > SMALL[1] / 4  # off-centre, where ray length and z differ by 10 % or more
    assert road[bottom][far[bottom]].sum() > 500, road[bottom][far[bottom]].sum()
    assert np.all(depth[road] > 0)


def test_the_moving_mask_is_every_pixel_a_moving_car_changes():
    scene = world_build.build_scene([0, 0], 4, moving_objects=2)
    K = world_render.kitti_intrinsics(*SMALL)
    _, d_cars, moving = world_render.FrameRenderer(scene, K, SMALL).render(0)
    _, d_empty, _ = world_render.FrameRenderer(dataclasses.replace(scene, cars=[]), K, SMALL).render(0)
    assert moving.sum() > 20
    assert np.array_equal(moving, d_cars != d_empty)
