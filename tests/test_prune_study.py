"""examples/prune_study.py: the plan of runs, skipping and resuming, the table; one tiny end-to-end run (slow)."""
from __future__ import annotations

import json
import math

import pytest
import torch
from conftest import load_example


def _args(study, tmp_path, *extra):
    a = study.build_parser().parse_args(["--data", "W", "--out", str(tmp_path / "o"), *extra])
    a.seeds, a.augs, a.methods = [0], ["all", "none"], ["dense-continued", "irregular", "filter", "pattern"]
    return a


def test_every_method_starts_from_the_shared_dense_run_and_trains_as_long(tmp_path):
    study = load_example("prune_study")
    jobs = study.commands(_args(study, tmp_path), "all", 0)
    assert [j.name for j in jobs] == ["all-s0/dense", "all-s0/dense-continued", "all-s0/irregular", "all-s0/filter",
                                      "all-s0/pattern"]
    dense = jobs[0]
    assert dense.train[dense.train.index("--steps") + 1] == "300" and "--aug" in dense.train
    assert dense.train[dense.train.index("--aug") + 1] == "augundo"
    for j in jobs[1:]:
        argv = j.train
        assert argv[argv.index("--init") + 1] == str(dense.run) and argv[argv.index("--steps") + 1] == "160"
        assert j.after == ["all-s0/dense"] and str(j.run / "last.pt") in j.eval
        method = argv[argv.index("--prune") + 1]
        assert method == ("none" if j.name.endswith("continued") else j.name.split("/")[1])
    assert "--train-sequences" in dense.train and "seq_00" in dense.train
    assert dense.eval[dense.eval.index("--vo-lengths") + 1] == "10,20,40,60,80"


def test_dense_root_runs_are_reused_not_trained(tmp_path, tiny_world):
    study = load_example("prune_study")
    jobs = study.commands(_args(study, tmp_path, "--dense-root", str(tmp_path / "d")), "none", 1)
    assert jobs[0].train is None and str(tmp_path / "d" / "none-s1" / "last.pt") in jobs[0].eval
    assert all(j.train[j.train.index("--init") + 1] == str(tmp_path / "d" / "none-s1") for j in jobs[1:])
    assert study.main(["--data", str(tiny_world), "--out", str(tmp_path / "o"), "--dense-root", str(tmp_path / "d")]) == 1


def test_finished_runs_are_skipped_and_partial_ones_resumed(tmp_path):
    study = load_example("prune_study")
    job = study.commands(_args(study, tmp_path), "all", 0)[2]
    assert [s[0] for s in study.job_steps(job)] == ["train", "eval"]
    job.run.mkdir(parents=True)
    (job.run / "last.pt").write_bytes(b"x")
    (job.run / "log.csv").write_text("step,loss\n1,0.5\n2,0.4\n")
    steps = study.job_steps(job)
    assert [s[0] for s in steps] == ["resume", "eval"] and steps[0][1][-1] == "--resume"
    (job.run / "log.csv").write_text("step,loss\n" + "".join(f"{i},0.4\n" for i in range(1, 161)))
    torch.save({"step": 120}, job.run / "last.pt")  # stopped while writing step 160's checkpoint: logged, not saved
    assert [s[0] for s in study.job_steps(job)] == ["resume", "eval"]  # was taken as finished (from log.csv)
    torch.save({"step": 160}, job.run / "last.pt")
    assert [s[0] for s in study.job_steps(job)] == ["eval"]
    job.metrics.parent.mkdir(parents=True)
    job.metrics.write_text(json.dumps({"depth": {"abs_rel": 0.2, "rmse": 5.0, "a1": 0.7},
                                       "odometry": {"seq_02": {"t_rel": 10.0, "r_rel": 3.0}}}))
    assert study.job_steps(job) == []
    row = study.read_row(job, "all", 0, "irregular")
    assert row["abs_rel"] == 0.2 and row["t_rel"] == 10.0 and row["sparsity"] == 0.0
    assert row["trapped"] is None  # a log without the diagnostics: unknown, not "not trapped"


def test_an_out_with_other_settings_is_refused_naming_them(tmp_path, tiny_world, capsys):
    """Its finished runs would be skipped, and the table's header would state the new settings."""
    study = load_example("prune_study")
    out = tmp_path / "o"
    assert study.check_settings(_args(study, tmp_path), out) is None  # writes study.json
    assert study.check_settings(_args(study, tmp_path, "--jobs", "1", "--checkpoint-every", "5"), out) is None
    assert study.check_settings(_args(study, tmp_path, "--size", "64X224", "--vo-lengths", "10, 20,40,60,80"),
                                out) is None  # another spelling of the same settings
    problem = study.check_settings(_args(study, tmp_path, "--sparsity", "0.3", "--dense-steps", "6"), out)
    assert "--dense-steps 300 there, 6 now" in problem and "--sparsity 0.556 there, 0.3 now" in problem
    assert study.main(["--data", str(tiny_world), "--out", str(out), "--sparsity", "0.3"]) == 1
    assert "holds a study with other settings" in capsys.readouterr().err


def test_a_wrong_data_folder_is_one_line_before_any_run(tmp_path, tiny_world, capsys):
    study = load_example("prune_study")
    out = tmp_path / "o"
    assert study.main(["--data", str(tmp_path / "nope"), "--out", str(out)]) == 1  # was: every run failed in turn
    assert "no such folder" in capsys.readouterr().err and not out.exists()
    assert study.main(["--data", str(tiny_world), "--out", str(out), "--train-sequences", "seq_09"]) == 1
    assert "no scene folder seq_09" in capsys.readouterr().err and not out.exists()


def test_time_limit_stops_running_and_waiting_jobs(tmp_path):
    import sys
    import time

    study = load_example("prune_study")
    sleep = [sys.executable, "-c", "import time; time.sleep(60)"]
    first = study.Job("a/dense", sleep, sleep, tmp_path / "a", tmp_path / "a" / "m.json", 10)
    second = study.Job("a/filter", sleep, sleep, tmp_path / "b", tmp_path / "b" / "m.json", 10, after=["a/dense"])
    t0 = time.monotonic()
    failed, stopped = study.run_jobs([first, second], 2, 1, tmp_path / "logs", time_limit=1.0)
    assert time.monotonic() - t0 < 30  # not the 60 s sleep
    assert failed == [] and stopped == ["a/dense", "a/filter"]
    quick = [sys.executable, "-c", "pass"]  # a limit that is not reached stops nothing
    done = study.Job("c/dense", quick, quick, tmp_path / "c", tmp_path / "c" / "m.json", 10)
    assert study.run_jobs([done], 2, 1, tmp_path / "logs", time_limit=60.0) == ([], [])


def test_table_has_mean_and_spread_over_seeds(tmp_path):
    study = load_example("prune_study")
    a = _args(study, tmp_path)
    rows = [{"aug": "all", "seed": s, "method": m, "abs_rel": 0.1 + 0.1 * s, "rmse": 5.0, "a1": 0.8, "t_rel": 10.0 + s,
             "r_rel": math.nan, "sparsity": 0.556 if m != "dense" else 0.0, "trapped": s == 0}
            for s in (0, 1) for m in ("dense", "pattern")]
    text = study.table(rows, a)
    assert "| Pattern pruned | on | 2 | 0.556 | 0.150 ± 0.071 | 5.00 ± 0.00 | 0.800 ± 0.000 | 10.50 ± 0.71 | n/a | 1/2 |" in text
    assert "| SC-Depth (dense) | on | 2 | 0.000 |" in text and "| off |" not in text
    one = study.table([r for r in rows if r["seed"] == 0], a)  # one seed: no spread shown, not a zero one
    assert "| Pattern pruned | on | 1 | 0.556 | 0.100 | 5.00 | 0.800 | 10.00 | n/a | 1/1 |" in one


def test_the_figure_waits_for_a_hard_pruned_run_then_shows_the_first_seed(tmp_path):
    from integrations.sc_depth.model.networks import DispResNet
    from integrations.sc_depth.pruning import Pruner

    study = load_example("prune_study")
    a = _args(study, tmp_path)
    plan = {(t, s): study.commands(a, t, s) for t in a.augs for s in a.seeds}
    assert study.figure_of(plan, a, tmp_path / "f.png") is None  # nothing pruned yet
    run = next(j.run for j in plan[("all", 0)] if j.name.endswith("/pattern"))
    run.mkdir(parents=True)
    Pruner({"depth": DispResNet(18)}, "pattern", out=run).hard_prune()
    assert study.figure_of(plan, a, tmp_path / "f.png") == tmp_path / "f.png"
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("extra,needle", [(("--jobs", "0"), "--jobs and --threads must be >= 1"),
                                          (("--augs", ","), "--augs names no setting"),
                                          (("--sparsity", "2"), "--sparsity must be in [0, 1), got 2.0"),
                                          (("--size", "32x96"), "size must be at least 64 on each side")])
def test_bad_settings_are_one_line_before_any_run(tmp_path, tiny_world, capsys, extra, needle):
    """--jobs 0 waited forever, --augs , was an IndexError, and a --sparsity or size that train
    refuses failed each pruned run only after the dense ones had trained."""
    study = load_example("prune_study")
    out = tmp_path / "o"
    assert study.main(["--data", str(tiny_world), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1 and err.count(needle) == 1, err
    assert not out.exists()


def test_dense_root_runs_trained_with_other_settings_are_refused(tmp_path, tiny_world, capsys):
    """The table's header stated the study's size for a dense row trained at another."""
    study = load_example("prune_study")
    for tag in ("all", "none"):
        run = tmp_path / "d" / f"{tag}-s0"
        run.mkdir(parents=True)
        torch.save({"step": 300}, run / "last.pt")
        (run / "config.json").write_text(json.dumps({"data": str(tiny_world), "size": [64, 96], "batch_size": 4,
                                                     "seed": 0, "train_sequences": ["seq_00"], "preset": "kitti-mono",
                                                     "aug": "augundo" if tag == "all" else "none"}))
    argv = ["--data", str(tiny_world), "--out", str(tmp_path / "o"), "--dense-root", str(tmp_path / "d"), "--seeds", "0"]
    assert study.main(argv) == 2
    err = capsys.readouterr().err
    assert "all-s0: --size 64x96 (the study: 64x224)" in err and "none-s0: --size 64x96" in err, err


def test_a_damaged_metrics_file_is_named(tmp_path):
    study = load_example("prune_study")
    job = study.commands(_args(study, tmp_path), "all", 0)[2]
    job.metrics.parent.mkdir(parents=True)
    job.metrics.write_text('{"depth": {"abs_rel"')
    with pytest.raises(ValueError, match=r"metrics\.json: damaged, not JSON"):  # was a bare JSONDecodeError
        study.read_row(job, "all", 0, "irregular")


def test_ctrl_c_stops_the_running_jobs(tmp_path, monkeypatch):
    import sys
    import time

    study = load_example("prune_study")
    sleep = [sys.executable, "-c", "import time; time.sleep(60)"]
    job = study.Job("a/dense", sleep, sleep, tmp_path / "a", tmp_path / "a" / "m.json", 10)
    procs = []
    real = study.subprocess.Popen

    class Interrupted:
        """A real subprocess; the scheduler's first look at it is the Ctrl-C."""

        def __init__(self, *a, **k):
            self.proc = real(*a, **k)
            procs.append(self.proc)

        def poll(self):
            raise KeyboardInterrupt

        def __getattr__(self, name):
            return getattr(self.proc, name)

    monkeypatch.setattr(study.subprocess, "Popen", Interrupted)
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        study.run_jobs([job], 1, 1, tmp_path / "logs")
    assert len(procs) == 1 and procs[0].poll() is not None and time.monotonic() - t0 < 30


@pytest.mark.slow
def test_tiny_study_runs_end_to_end(tiny_world, tmp_path):
    study = load_example("prune_study")
    out = tmp_path / "s"
    assert study.main(["--data", str(tiny_world), "--out", str(out), "--seeds", "0", "--augs", "all",
                       "--methods", "dense-continued,pattern", "--size", "64x224", "--batch-size", "1",
                       "--dense-steps", "1", "--admm-steps", "1", "--finetune-steps", "1", "--val-every", "0",
                       "--vo-lengths", "1,2", "--jobs", "2"]) == 0
    text = (out / "table.md").read_text()
    assert "Pattern pruned" in text and "SC-Depth (dense, continued)" in text
    assert len((out / "results.csv").read_text().splitlines()) == 4
    assert (out / "pruning.png").is_file()
