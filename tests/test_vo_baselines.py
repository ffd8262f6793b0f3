"""examples/vo_baselines.py: the same settings for every method, SC-Depth runs read from --scdepth-root, resume."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import load_example

from integrations.sc_depth.metrics import write_kitti_poses


def _fake_scdepth_runs(root: Path, world: Path, seeds) -> None:
    """SC-Depth evals as its eval writes them: the ground truth (a perfect run) and its metrics.json."""
    gt = np.loadtxt(world / "seq_02" / "poses.txt").reshape(-1, 3, 4)
    for name in ("standard", "all"):
        for s in seeds:
            ev = root / f"{name}-s{s}" / "eval"
            ev.mkdir(parents=True)
            write_kitti_poses(ev / "seq_02.txt", gt * np.array([1, 1, 1, 2.0]))  # any scale: aligned later
            (ev / "metrics.json").write_text(json.dumps({"odometry": {}}))
            t_fwd = 0.0 if name == "standard" else 0.01  # standard's runs "trapped", augundo's not
            (ev.parent / "log.csv").write_text("step,t_norm,t_fwd\n" + "".join(
                f"{i},0.01,{t_fwd}\n" for i in range(1, 61)))


def test_every_learned_method_gets_the_same_frames_steps_batch_and_seeds(tmp_path):
    ex = load_example("vo_baselines")
    a = ex.build_parser().parse_args(["--out", str(tmp_path), "--seeds", "0,1,2", "--steps", "7", "--max-frames", "20"])
    a.data = tmp_path / "world"
    jobs = ex.make_jobs(a)
    assert sorted(j.name for j in jobs) == sorted([f"{m}-s{s}" for m in ex.METHODS if m != "geometric"
                                                   for s in (0, 1, 2)] + ["geometric"])
    for job in jobs:
        if job.name == "geometric":  # tracks the learned methods' frames (it tracked the stored size)
            assert job.commands[0][job.commands[0].index("--size") + 1] == "64x224"
            continue
        train = job.commands[0]
        flags = dict(zip(train, train[1:]))  # each flag to the word after it
        assert (flags["--steps"], flags["--batch-size"], flags["--size"], flags["--train-sequences"],
                flags["--max-frames"]) == ("7", "4", "64x224", "seq_00", "20"), job.name
        assert flags["--seed"] == job.name[-1]
        assert "--vo-lengths" in job.commands[1]


def test_table_picture_and_resume_with_scdepth_runs_from_a_root(tiny_world, tmp_path, capsys):
    ex = load_example("vo_baselines")
    world = tmp_path / "world"
    shutil.copytree(tiny_world, world)
    root = tmp_path / "scdepth"
    _fake_scdepth_runs(root, world, (0, 1))
    out = tmp_path / "out"
    argv = ["--data", str(world), "--out", str(out), "--seeds", "0,1", "--steps", "2", "--size", "32x96",
            "--deepvo-width", "0.125", "--deepvo-val-every", "1", "--vo-lengths", "2,4,6", "--jobs", "2",
            "--scdepth-root", str(root), "--methods", "scdepth-standard,scdepth-augundo,deepvo-none,geometric"]
    assert ex.main(argv) == 0
    text = (out / "table.md").read_text()
    lines = text.splitlines()
    assert lines[0].startswith("| Seq. | SC-Depth standard t_rel (%)") and "DeepVO (unaligned) ATE (m)" in lines[0]
    rows = {line.split(" | ")[0].strip("| "): line for line in lines if line.startswith("| seq_02") or
            line.startswith("| mean")}
    assert set(rows) == {"seq_02", "mean"}
    assert rows["seq_02"].split(" | ")[1] == "0.00 ± 0.00"  # a perfect SC-Depth run, scale aligned, two seeds
    assert "±" in rows["mean"] and (out / "trajectories.png").stat().st_size > 10_000
    trapped = {line.split(" | ")[0].strip("| "): line.split(" | ")[-1].strip(" |") for line in lines
               if line.startswith("| SC-Depth") or line.startswith("| DeepVO | scale")}
    assert trapped == {"SC-Depth standard": "2/2", "SC-Depth augundo": "0/2", "DeepVO": "-"}
    results = json.loads((out / "results.json").read_text())
    assert len(results["deepvo-none"]["scale"]["seq_02"]) == 2 and len(results["geometric"]["scale"]["seq_02"]) == 1
    assert set(results["deepvo-none"]) == {"scale", "none"}
    assert (out / "runs" / "deepvo-none-s1" / "eval" / "seq_02.txt").is_file()
    capsys.readouterr()
    assert ex.main(argv) == 0  # resumable: nothing left to run
    assert "0 run(s) to do" in capsys.readouterr().out
    assert ex.main([*argv, "--steps", "3"]) == 1  # runs of OUT with other settings are not reused silently
    assert "deepvo-none-s0 was trained with other settings ({'steps': 2})" in capsys.readouterr().err
    assert ex.main([*argv, "--deepvo-width", "0.5"]) == 1  # and with other DeepVO options (was reused)
    assert "deepvo-none-s0 was trained with other settings ({'width': " in capsys.readouterr().err
    other = tmp_path / "other_world"  # the same frames in another folder: another --data (was reused, and scored
    shutil.copytree(world, other)    # the old trajectories against the new world's poses)
    assert ex.main([*argv[:1], str(other), *argv[2:]]) == 1
    err = capsys.readouterr().err
    assert "deepvo-none-s0 was trained with other settings ({'data': " in err
    assert "geometric/eval was evaluated on another --data" in err
    assert ex.main([*argv, "--size", "64x96"]) == 1  # and the geometric VO's eval at another size
    assert "geometric/eval was evaluated at another size ([32, 96], not --size 64x96)" in capsys.readouterr().err
    shutil.rmtree(root / "all-s1")
    assert ex.main(argv) == 1
    assert "all-s1/eval/metrics.json does not exist" in capsys.readouterr().err


def test_bad_worlds_and_lengths_are_one_line_before_any_training(tiny_world, tmp_path, capsys):
    ex = load_example("vo_baselines")
    world = Path(shutil.copytree(tiny_world, tmp_path / "world"))
    argv = ["--data", str(world), "--out", str(tmp_path / "out"), "--seeds", "0", "--steps", "1", "--size", "64x96"]
    assert ex.main(argv + ["--vo-lengths", "1000"]) == 1  # was a traceback from score(), after all the training
    err = capsys.readouterr().err
    assert "Traceback" not in err and not (tmp_path / "out" / "runs").exists()
    assert "--vo-lengths on the test sequence" in err and "no segment fits" in err and "is 1000 m" in err, err
    other = tmp_path / "notaworld"
    other.mkdir()
    (other / "x.txt").write_text("x")
    assert ex.main(["--data", str(other), "--out", str(tmp_path / "o2")]) == 1  # was a message about --out
    assert f"--data {other}: no test.txt" in capsys.readouterr().err
    (seq,) = (world / "test.txt").read_text().split()
    (world / seq / "poses.txt").unlink()
    assert ex.main(argv) == 1
    assert "no poses.txt, so its odometry cannot be scored" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        ex.main(["--out", str(tmp_path / "o3"), "--frames", "2"])
    assert e.value.code == 2 and "--frames must be >= 3" in capsys.readouterr().err


def test_repeated_seeds_and_methods_run_once(tmp_path, monkeypatch):
    study = load_example("vo_baselines")
    seen = {}
    monkeypatch.setattr(study, "_study", lambda a: seen.update(seeds=a.seeds, methods=a.methods) or 0)
    assert study.main(["--out", str(tmp_path), "--seeds", "0,0,1,2", "--methods",
                       "scdepth-augundo,geometric,scdepth-augundo"]) == 0
    assert seen == {"seeds": (0, 1, 2), "methods": ["scdepth-augundo", "geometric"]}


@pytest.mark.parametrize("extra,needle", [(("--seeds", "-1"), "--seed must be >= 0, got -1"),
                                          (("--max-frames", "-3"), "--max-frames must be >= 3, got -3"),
                                          (("--deepvo-width", "0"), "--width must be > 0.0, got 0.0"),
                                          (("--deepvo-hidden", "0"), "--hidden must be >= 1, got 0"),
                                          (("--deepvo-patience", "-1"), "--patience must be >= 0, got -1"),
                                          (("--size", "32x96"), "size must be at least 64 on each side")])
def test_the_runs_options_are_checked_before_any_run(tmp_path, capsys, extra, needle):
    """Each run failed after its start-up and the study ended with "rerun to resume", which could not
    help; --deepvo-hidden 0 trained the default size and then refused its own folder. The planned
    train commands are checked by each trainer's own options."""
    ex = load_example("vo_baselines")
    with pytest.raises(SystemExit) as e:
        ex.main(["--out", str(tmp_path / "o"), *extra])
    assert e.value.code == 2 and needle in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_a_training_sequence_that_is_not_there_is_refused_before_any_run(tiny_world, tmp_path, capsys):
    ex = load_example("vo_baselines")
    argv = ["--data", str(tiny_world), "--out", str(tmp_path / "o"), "--train-sequences", "seq_09", "--size", "64x96"]
    assert ex.main(argv) == 1
    assert "no scene folder seq_09" in capsys.readouterr().err and not (tmp_path / "o" / "runs").exists()
