"""The geometric monocular VO: a rendered two-view motion, degenerate pairs, the eval's files, bad input."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from integrations.geometric_vo.__main__ import main as cli
from integrations.geometric_vo.vo import VOSettings, run_sequence, step
from integrations.sc_depth.metrics import read_kitti_poses
from integrations.world import build, render
from integrations.world.scene import rot_x, rot_y

SIZE = (128, 416)


def _angle(rot: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(rot) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module")
def two_views():
    """Frames before and after a known motion (3 deg yaw, 1 deg pitch, 1 m forward, 0.2 m right), rendered
    by the world's renderer from a static scene; the motion is the pose of view 1 in view 0."""
    scene = build.build_scene([7, 0], 30, moving_objects=0)
    motion = np.eye(4)
    motion[:3, :3] = rot_y(np.radians(3.0)) @ rot_x(np.radians(1.0))
    motion[:3, 3] = [0.2, 0.0, 1.0]
    p0 = scene.poses[15]
    K = render.kitti_intrinsics(*SIZE)
    renderer = render.FrameRenderer(dataclasses.replace(scene, poses=np.stack([p0, p0 @ motion])), K, SIZE)
    return renderer.render(0)[0], renderer.render(1)[0], K, motion


def test_recovers_a_rendered_two_view_motion_within_a_degree(two_views):
    a, b, K, motion = two_views
    for features in ("fast", "orb"):
        rel, status, tracks, inliers = step(a, b, K, VOSettings(features=features))
        assert status == "ok" and inliers >= 50, (features, tracks, inliers)
        assert _angle(rel[:3, :3].T @ motion[:3, :3]) < 1.0, features
        assert np.linalg.norm(rel[:3, 3]) == pytest.approx(1.0)  # monocular: unit length
        if features == "fast":  # the default; ORB's multi-scale corners give a noisier direction (~3-17 deg)
            direction = motion[:3, 3] / np.linalg.norm(motion[:3, 3])
            assert np.degrees(np.arccos(rel[:3, 3] @ direction)) < 5.0


def test_degenerate_pairs_keep_the_previous_motion_or_stand_still(two_views):
    a, b, K, motion = two_views
    blank = np.full_like(a, 128)
    poses, results = run_sequence([a, b, blank, b, b], K)
    assert [r.status for r in results] == ["ok", "few_features", "few_features", "no_motion"]
    assert np.allclose(results[1].rel, results[0].rel) and np.allclose(results[2].rel, results[0].rel)
    assert np.allclose(results[3].rel, np.eye(4))  # no parallax: the camera stands still
    assert poses.shape == (5, 4, 4) and np.allclose(poses[0], np.eye(4)) and np.allclose(poses[3], poses[4])
    _, first = run_sequence([blank, blank], K)
    assert first[0].status == "few_features" and np.allclose(first[0].rel, np.eye(4))  # nothing before: identity


def test_tracks_on_one_line_are_a_pair_without_an_essential_matrix():
    from integrations.geometric_vo.vo import two_view

    K = np.array([[130.0, 0, 110], [0, 123, 30], [0, 0, 1]])
    p0 = np.stack([np.linspace(10, 200, 20), np.full(20, 30.0)], 1).astype(np.float32)  # one image row
    p1 = (p0 + [5, 0]).astype(np.float32)
    assert two_view(p0, p1, K, VOSettings()) == (None, "no_essential", 0)  # was: cv2.error out of the solver


def test_eval_writes_the_files_of_every_vo_eval(tiny_world, tmp_path, capsys):
    out = tmp_path / "eval"
    assert cli(["eval", "--data", str(tiny_world), "--out", str(out), "--vo-lengths", "2,4,6"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    (seq,) = m["odometry"]
    assert m["align"] == "scale" and set(m["odometry_by_align"]) == {"scale", "7dof"}
    assert {"t_rel", "r_rel", "ate", "rpe_t", "rpe_r"} <= set(m["odometry"][seq])
    assert sum(m["pairs"][seq].values()) == 11 and m["method"] == "geometric_vo"
    assert read_kitti_poses(out / f"{seq}.txt").shape == (12, 4, 4)
    assert (out / f"trajectory_{seq}.png").is_file()
    assert "pairs" in capsys.readouterr().out


def test_bad_input_gets_a_clear_error(tiny_world, tmp_path, capsys):
    base = ["eval", "--out", str(tmp_path / "e")]
    assert cli(base + ["--data", str(tmp_path / "missing")]) == 1
    assert "test.txt not found" in capsys.readouterr().err
    assert cli(base + ["--data", str(tiny_world), "--sequences", "seq_09"]) == 1
    assert "seq_09 not found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli(base + ["--data", str(tiny_world), "--max-features", "3"])
    assert e.value.code == 2 and "max_features must be >= 8" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli(base + ["--data", str(tiny_world), "--align", "sim3"])
    assert "--align takes a comma list" in capsys.readouterr().err
    with pytest.raises(ValueError, match="features must be one of"):
        VOSettings(features="sift")
    with pytest.raises(ValueError, match="image must be"):
        step(np.zeros((4, 4, 2), np.uint8), np.zeros((4, 4, 2), np.uint8), np.eye(3), VOSettings())
    with pytest.raises(ValueError, match="at least 2 frames"):
        run_sequence([np.zeros((32, 32, 3), np.uint8)], np.eye(3))


def test_odd_frames_flags_and_folders_are_one_line(tiny_world, tmp_path, capsys):
    import shutil

    import cv2

    data = Path(shutil.copytree(tiny_world, tmp_path / "world"))
    (seq,) = (data / "test.txt").read_text().split()
    target = data / seq / "000004.jpg"
    image = cv2.imread(str(target))
    cv2.imwrite(str(target), cv2.resize(image, (image.shape[1] * 2, image.shape[0])))
    assert cli(["eval", "--data", str(data), "--out", str(tmp_path / "e"), "--vo-lengths", "2"]) == 1  # was cv2.error
    err = capsys.readouterr().err
    assert "Traceback" not in err and "000004.jpg is" in err and "first frame" in err
    (tmp_path / "afile").write_text("")
    assert cli(["eval", "--data", str(tiny_world), "--out", str(tmp_path / "afile")]) == 1  # was FileExistsError
    assert "afile is a file" in capsys.readouterr().err
    for flag in ("--min-parallax", "--ransac-threshold"):
        with pytest.raises(SystemExit) as e:
            cli(["eval", "--data", str(tiny_world), "--out", str(tmp_path / "e"), flag, "inf"])  # were accepted
        assert e.value.code == 2 and "must be a finite number" in capsys.readouterr().err


def test_a_test_sequence_without_poses_warns_that_it_has_no_odometry(tiny_world, tmp_path, capsys):
    import shutil

    data = Path(shutil.copytree(tiny_world, tmp_path / "world"))
    (seq,) = (data / "test.txt").read_text().split()
    (data / seq / "poses.txt").unlink()
    assert cli(["eval", "--data", str(data), "--out", str(tmp_path / "e"), "--vo-lengths", "2"]) == 0
    assert f"{seq}: no poses.txt, so no odometry metrics" in capsys.readouterr().err


def test_frames_narrowed_in_width_only_are_area_averaged(tiny_world):
    """A --size that keeps the height but narrows the width shrinks the frame (a review: the geometric
    VO chose the interpolation by the height alone, bilinear here, unlike the learned methods' frames)."""
    import cv2
    import numpy as np

    from integrations.world.layout import resize_image

    image = np.random.default_rng(0).integers(0, 256, (64, 224, 3), dtype=np.uint8)
    assert np.array_equal(resize_image(image, (64, 96)), cv2.resize(image, (96, 64), interpolation=cv2.INTER_AREA))
    assert np.array_equal(resize_image(image, (128, 448)), cv2.resize(image, (448, 128), interpolation=cv2.INTER_LINEAR))
    assert resize_image(image, (64, 224)) is image
    # the geometric VO's own frames (the code the review found) go through it
    from integrations.geometric_vo.evaluate import _frames
    from integrations.world.layout import load_image, read_sequence

    seq = read_sequence(tiny_world / "seq_00")
    h = load_image(seq.frames[0]).shape[0]
    first = next(_frames(seq, (h, 96)))  # not an exact half, where bilinear and area agree
    assert np.array_equal(first, cv2.resize(load_image(seq.frames[0]), (96, h), interpolation=cv2.INTER_AREA))


def test_a_still_pair_does_not_become_the_motion_kept_for_a_later_degenerate_pair(two_views):
    """[a, b, b, blank]: the blank pair keeps the last *estimated* motion (a -> b), not the still
    pair's identity (the fixture of the test above ends with the still pair, which hid that)."""
    a, b, K, _ = two_views
    _, results = run_sequence([a, b, b, np.full_like(a, 128)], K)
    assert [r.status for r in results] == ["ok", "no_motion", "few_features"]
    assert np.allclose(results[2].rel, results[0].rel)


def test_the_forward_backward_check_drops_tracks(two_views):
    from integrations.geometric_vo.vo import detect, to_gray, track

    a, b, _, _ = two_views
    g0, g1 = to_gray(a), to_gray(b)
    p0 = detect(g0, VOSettings())
    assert len(track(g0, g1, p0, VOSettings(fb_threshold=1e-3))[0]) < len(track(g0, g1, p0, VOSettings())[0])


def test_unscaled_alignments_and_an_out_under_a_file_are_refused_before_any_tracking(tiny_world, tmp_path, capsys,
                                                                                     monkeypatch):
    """--align none scored a trajectory of unit steps against metres; an --out under a file was found
    only after every sequence had been tracked."""
    import integrations.geometric_vo.evaluate as gev

    monkeypatch.setattr(gev, "run_sequence", lambda *a, **k: pytest.fail("tracked before the check"))
    assert cli(["eval", "--data", str(tiny_world), "--out", str(tmp_path / "e"), "--align", "none,scale"]) == 1
    assert "--align none: the geometric VO's steps have unit length" in capsys.readouterr().err
    (tmp_path / "afile").write_text("x")
    assert cli(["eval", "--data", str(tiny_world), "--out", str(tmp_path / "afile" / "e")]) == 1
    assert "afile is a file, not a folder" in capsys.readouterr().err
