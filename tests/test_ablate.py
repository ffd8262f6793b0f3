"""The ablation runner (``python -m integrations.sc_depth ablate``) and the trainer's ``--degree``."""
from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

import augundo
from integrations.sc_depth import ablate
from integrations.sc_depth.degrees import build_pipeline, parse_degrees

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--steps", "1", "--size", "64x96", "--batch-size", "2", "--max-frames", "8", "--val-every", "0",
        "--min-valid", "100", "--no-progress"]
EVAL = ["--vo-lengths", "1,2"]


def _argv(world: Path, out: Path, *extra: str) -> list[str]:
    return ["--data", str(world), "--out", str(out), "--codes", "FLP,ROT", "--seeds", "2", *EVAL, *TINY, *extra]


def _rows(out: Path) -> list[dict]:
    with (out / "results.csv").open() as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def done(tiny_world: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ablate") / "abl"
    assert ablate.main(_argv(tiny_world, out)) == 0
    return out


def test_a_tiny_ablation_writes_every_output_with_the_right_rows(done):
    rows = _rows(done)
    assert sorted((r["variant"], r["seed"]) for r in rows) == sorted(
        (v, s) for v in ("all", "-FLP", "-ROT") for s in ("0", "1"))
    assert all(r["status"] == "ok" and r["steps"] == "1" for r in rows)
    assert {r["disabled"] for r in rows if r["variant"] == "-ROT"} == {"ROT"}
    assert all(0 < float(r["abs_rel"]) < 10 for r in rows)
    table = (done / "table.md").read_text().splitlines()
    assert table[0].split("|")[1:-1] == [" variant ", " BRI ", " CON ", " SAT ", " HUE ", " FLP ", " TRN ", " ROT ",
                                         " abs_rel ", " rmse ", " a1 ", " t_rel ", " seeds ",
                                         " trapped "]
    no_rot = next(line for line in table if line.startswith("| -ROT "))
    cells = [c.strip() for c in no_rot.split("|")[1:-1]]
    assert cells[1:8] == ["x", "x", "x", "x", "x", "x", ""] and cells[-2] == "2/2" and "±" in cells[8]
    assert re.fullmatch(r"[0-2]/2", cells[-1])  # trapped, of the 2 runs (each log has t_fwd and t_norm)
    assert {r["trapped"] for r in rows} <= {"True", "False"}
    assert sum("**" in line.split("|")[9] for line in table[2:]) == 1  # one best abs_rel, in bold
    assert (done / "ablation.png").stat().st_size > 1000
    cfg = json.loads((done / "runs" / "no-FLP-s1" / "config.json").read_text())
    assert cfg["aug"] == "augundo" and cfg["disable"] == ["FLP"] and cfg["seed"] == 1


def test_a_rerun_does_no_training(done, tiny_world, monkeypatch):
    import integrations.sc_depth.trainer as trainer

    def refuse(*a, **k):
        raise AssertionError("a finished run was trained again")

    monkeypatch.setattr(trainer, "train", refuse)
    before = {p: p.stat().st_mtime_ns for p in done.glob("runs/*/last.pt")}
    assert ablate.main(_argv(tiny_world, done)) == 0
    assert {p: p.stat().st_mtime_ns for p in done.glob("runs/*/last.pt")} == before


def test_a_failing_run_is_reported_and_the_others_complete(tiny_world, tmp_path, capsys):
    out = tmp_path / "abl"
    bad = out / "runs" / "no-ROT-s0"
    bad.mkdir(parents=True)
    (bad / "last.pt").write_bytes(b"not a checkpoint")  # resumed, and damaged
    assert ablate.main(_argv(tiny_world, out, "--seeds", "1", "--codes", "ROT")) == 1
    rows = {r["variant"]: r for r in _rows(out)}
    assert rows["-ROT"]["status"] == "failed" and "last.pt" in rows["-ROT"]["error"]
    assert rows["all"]["status"] == "ok"
    assert "1 of 2 runs failed: no-ROT-s0" in capsys.readouterr().err
    assert "| -ROT |" in (out / "table.md").read_text()  # listed, with dashes: 0/1 seeds


def test_dry_run_lines_work_when_run_and_collect_merges_them(tiny_world, tmp_path, capsys):
    out = tmp_path / "abl"
    argv = _argv(tiny_world, out, "--seeds", "1", "--codes", "ROT", "--baselines", "none", "--dry-run",
                 "--python", sys.executable)
    assert ablate.main(argv) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3 and all(" train " in line and " && " in line and " eval " in line for line in lines)
    assert not (out / "runs").exists()  # nothing ran
    none_line = next(line for line in lines if "--aug none" in line)
    subprocess.run(["bash", "-c", none_line], cwd=ROOT, check=True, capture_output=True)
    assert ablate.main(["--collect", str(out)]) == 0
    (row,) = _rows(out)
    assert row["variant"] == "none" and row["status"] == "ok" and row["seconds"] == ""
    assert all(row[k] not in ("", "nan") for k in ablate.DEPTH_KEYS) and {"mae", "imae", "irmse"} <= set(row)
    # the same line again: the run is finished, so nothing is trained or evaluated (was: "already holds a run")
    run = out / "runs" / "none-s0"
    stamp = (run / "last.pt").stat().st_mtime_ns, (run / "eval" / "metrics.json").stat().st_mtime_ns
    subprocess.run(["bash", "-c", none_line], cwd=ROOT, check=True, capture_output=True)
    assert ((run / "last.pt").stat().st_mtime_ns, (run / "eval" / "metrics.json").stat().st_mtime_ns) == stamp
    # killed after training, before eval: the line resumes (0 more steps) and evaluates
    (run / "eval" / "metrics.json").unlink()
    subprocess.run(["bash", "-c", none_line], cwd=ROOT, check=True, capture_output=True)
    assert (run / "eval" / "metrics.json").is_file()
    # killed while eval wrote metrics.json: evaluated again (was: a damaged file counted as done)
    (run / "eval" / "metrics.json").write_text('{"depth": {"abs_')
    subprocess.run(["bash", "-c", none_line], cwd=ROOT, check=True, capture_output=True)
    assert ablate.is_done(run)


def test_a_wrong_data_folder_is_refused_before_any_run(tiny_world, tmp_path, capsys):
    out = tmp_path / "abl"
    with pytest.raises(SystemExit):
        ablate.main(_argv(tmp_path / "nope", out))  # was: every run started and failed in turn, then a table
    assert f"--data {tmp_path / 'nope'}: no such folder" in capsys.readouterr().err and not out.exists()
    with pytest.raises(SystemExit):
        ablate.main(_argv(tiny_world, out, "--train-sequences", "seq_09"))
    assert "no scene folder seq_09" in capsys.readouterr().err and not out.exists()


def test_a_run_killed_with_best_pt_but_no_last_pt_starts_afresh(tiny_world, tmp_path):
    out = tmp_path / "abl"
    run = out / "runs" / "all-s0"
    run.mkdir(parents=True)
    (run / "best.pt").write_bytes(b"from a run killed before its first last.pt")
    (run / "log.csv").write_text("step,loss\n1,0.5\n")
    assert ablate.main(_argv(tiny_world, out, "--seeds", "1", "--codes", "none")) == 0  # was FileExistsError forever
    assert (run / "last.pt").is_file() and (run / "eval" / "metrics.json").is_file()


def test_finished_runs_trained_with_other_options_are_not_reused(done, tiny_world, capsys):
    argv = _argv(tiny_world, done)
    argv[argv.index("--steps") + 1] = "2"
    assert ablate.main(argv) == 2
    err = capsys.readouterr().err
    assert "trained or evaluated with other options" in err and "steps 1 (now 2)" in err


def test_plan_removes_repeats_and_collect_keeps_the_plan_order():
    assert ablate.parse_sweep("ROT:10,10,5") == [("ROT", 10.0), ("ROT", 5.0)]
    rows = [{"variant": v, "seed": 0} for v in ("ROT=5", "naive", "-FLP", "none", "ROT=10", "all", "-BRI", "standard")]
    order = sorted(rows, key=lambda r: ablate._row_order(r, ["BRI", "CON", "FLP"]))
    assert [r["variant"] for r in order] == ["all", "-BRI", "-FLP", *ablate.BASELINES, "ROT=5", "ROT=10"]
    assert [v.label for v in ablate.plan(["BRI"], list(ablate.BASELINES), [])] == ["all", "-BRI", *ablate.BASELINES]


def test_eval_runs_on_the_training_device(tiny_world, tmp_path, capsys):
    for extra, device in ((["--device", "cuda"], "cuda"), (["--device=cuda"], "cuda"), ([], "cpu")):
        argv = _argv(tiny_world, tmp_path / "x", "--seeds", "1", "--codes", "none", "--dry-run", *extra)
        assert ablate.main(argv) == 0
        lines = capsys.readouterr().out.strip().splitlines()
        assert lines and all(line.split(" eval ", 1)[1].count(f"--device {device}") == 1 for line in lines)


def test_a_degree_on_a_disabled_code_is_refused():
    with pytest.raises(ValueError, match="disabled code"):
        build_pipeline("kitti-mono", ["ROT"], "ROT:5")
    assert "ROT" in build_pipeline("kitti-mono", ["FLP"], "ROT:5").codes


def test_collect_and_the_flags_give_clear_errors(tiny_world, tmp_path, capsys):
    assert ablate.main(["--collect", str(tmp_path / "nothing")]) == 1
    assert "no run folders" in capsys.readouterr().err
    for extra, needle in ((["--codes", "RZD"], "not in preset 'kitti-mono'"),
                          (["--baselines", "fancy"], "unknown fancy"),
                          (["--sweep", "FLP:1"], "FLP has no degree"),
                          (["--sweep", "ROT"], "expected CODE:v1,v2"),
                          (["--seed", "3"], "set by the runner"),
                          (["--stepz", "3"], "unknown or bad train option"),
                          (["--see", "3"], "unknown or bad train option"),  # an abbreviation of --seed
                          (["--ou", "elsewhere"], "unknown or bad train option"),
                          (["--config", "c.json"], "could set the runner's own options"),
                          (["--steps", "0"], "--steps"),  # ranges are checked once, up front
                          (["--batch-size", "-1"], "--batch-size"),
                          (["--disable", "ROT"], "set by the runner"),
                          (["--sweep", "ROT:10.0000001"], "at most 6 significant digits")):
        with pytest.raises(SystemExit):
            ablate.main(_argv(tiny_world, tmp_path / "x", *extra))
        assert needle in capsys.readouterr().err


def test_sweep_runs_are_named_by_degree_and_plotted(tiny_world, tmp_path):
    out = tmp_path / "abl"
    assert ablate.main(["--data", str(tiny_world), "--out", str(out), "--codes", "none", "--seeds", "1",
                        "--sweep", "ROT:15", *EVAL, *TINY]) == 0
    rows = {r["variant"]: r for r in _rows(out)}
    assert set(rows) == {"all", "ROT=15"} and rows["ROT=15"]["degree"] == "ROT:15"
    assert json.loads((out / "runs" / "deg-ROT-15-s0" / "config.json").read_text())["degree"] == "ROT:15"
    assert (out / "sweep.png").stat().st_size > 1000


def test_variant_folders_round_trip():
    for v in ablate.plan(["FLP", "RZD"], ["standard", "none", "naive"], [("TRN", 0.2)]):
        assert ablate.Variant.from_slug(v.slug) == v
    with pytest.raises(ValueError, match="not a variant name"):
        ablate.Variant.from_slug("fancy")


# ------------------------------------------------------------------------------ --degree


def test_degrees_replace_the_presets_range_or_append_the_op():
    t = build_pipeline("kitti-mono", degree="ROT:10,BRI:0.2").transforms
    assert [x for x in t if isinstance(x, augundo.Rotate)][0].range == (-10.0, 10.0)
    assert [x for x in t if isinstance(x, augundo.Brightness)][0].range == (0.8, 1.2)
    assert len(t) == len(augundo.preset("kitti-mono").transforms)
    rz = build_pipeline("kitti-mono", degree="RZD:0.6").transforms[-1]
    assert isinstance(rz, augundo.Resize) and rz.range == (0.6, 1.0) and rz.p == 0.5
    merged = [x for x in build_pipeline("void-mono", degree="RZU:1.2").transforms if isinstance(x, augundo.Resize)]
    assert len(merged) == 1 and merged[0].range == (0.8, 1.2)  # one resize decision, both sides
    assert build_pipeline("kitti-completion", degree="RZD:0.5").transforms[-2].range == (0.5, 1.2)


@pytest.mark.parametrize("text,needle", [("ROT", "expected CODE:VALUE"), ("FLP:1", "FLP has no degree"),
                                         ("ROT:ten", "not a number"), ("RZD:1.2", "RZD takes a value in (0, 1)"),
                                         ("BRI:1.5", "BRI takes a value in [0, 1]")])
def test_bad_degrees_are_named(text, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        parse_degrees(text)
    assert parse_degrees(None) == {} and parse_degrees("hue:0.05") == {"HUE": 0.05}


def test_trapped_reads_the_end_of_a_log(tmp_path):
    from integrations.sc_depth.stats import trapped, trapped_count

    def log(rows: list[tuple[float, float]], header: str = "step,t_norm,t_fwd,skipped") -> Path:
        path = tmp_path / f"log{len(list(tmp_path.iterdir()))}.csv"
        path.write_text(header + "\n" + "".join(f"{i},{n},{f},0\n" for i, (n, f) in enumerate(rows, 1)))
        return path

    escaped_late = [(0.01, 0.0)] * 100 + [(0.01, 0.009)] * 50  # order learned over the last 50 steps
    assert trapped(log(escaped_late)) is False
    assert trapped(log(escaped_late[:100])) is True  # order-blind: |t_fwd| < 0.1 t_norm
    assert trapped(log([(0.01, 0.009)] * 100 + [(0.01, 0.0)] * 50)) is True  # fell back in
    assert trapped(log([(0.01, -0.002)] * 60)) is False  # backwards but order-aware: not the phase
    assert trapped(log([(0.01, 0.0)] * 10 + [(float("nan"), float("nan"))] * 60)) is True  # skipped rows ignored
    assert trapped(log([(0.01, 0.0)] * 3, header="step,loss,photo,skipped")) is None  # no diagnostics
    assert trapped(tmp_path / "missing.csv") is None
    assert trapped_count([True, False, None, True]) == "2/3" and trapped_count([None]) == "-"


def _copy_of(done: Path, tmp_path: Path) -> Path:
    import shutil

    return Path(shutil.copytree(done, tmp_path / "abl"))


def test_a_damaged_config_of_a_finished_run_is_named(done, tiny_world, tmp_path, capsys):
    out = _copy_of(done, tmp_path)
    (out / "runs" / "no-ROT-s1" / "config.json").write_text("")
    assert ablate.main(_argv(tiny_world, out)) == 1  # was: ValueError "too many values to unpack" (a traceback)
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1 and "no-ROT-s1/config.json" in err, err


def test_a_damaged_metrics_file_is_named_by_collect_and_redone_by_a_rerun(done, tiny_world, tmp_path, capsys):
    out = _copy_of(done, tmp_path)
    metrics = out / "runs" / "all-s0" / "eval" / "metrics.json"
    metrics.write_text(metrics.read_text()[:20])  # cut short by a crash
    assert ablate.main(["--collect", str(out)]) == 1  # was: a JSONDecodeError without the file
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(metrics) in err and "not JSON" in err, err
    assert not ablate.is_done(metrics.parents[1])
    assert ablate.main(_argv(tiny_world, out)) == 0  # the run is evaluated again (was: counted as done)
    assert json.loads(metrics.read_text())["depth"]["abs_rel"] > 0


def test_a_log_with_a_damaged_value_is_named(tmp_path):
    from integrations.sc_depth.stats import trapped

    log = tmp_path / "log.csv"
    log.write_text("step,loss,t_fwd,t_norm\n1,0.5,abc,0.01\n")
    with pytest.raises(ValueError, match=r"log\.csv: a t_fwd or t_norm value is not a number"):
        trapped(log)


def test_a_resumed_run_counts_the_steps_its_log_ran_not_its_first_config(done, tiny_world, tmp_path, capsys):
    """config.json is written when a run starts and kept by --resume (a review's case: started with
    --steps 100, resumed to 300; a rerun with 300 was refused and one with 100 reused the run)."""
    out = _copy_of(done, tmp_path)
    for config in (out / "runs").glob("*/config.json"):
        config.write_text(json.dumps({**json.loads(config.read_text()), "steps": 7}))  # the logs end at step 1
    assert ablate.main(_argv(tiny_world, out)) == 0  # --steps 1, what the runs ran: nothing to train
    argv = _argv(tiny_world, out)
    argv[argv.index("--steps") + 1] = "7"
    assert ablate.main(argv) == 2 and "steps 1 (now 7)" in capsys.readouterr().err


def test_a_run_whose_metrics_were_deleted_is_pending_not_ok(done, tmp_path):
    out = _copy_of(done, tmp_path)
    (out / "runs" / "all-s0" / "eval" / "metrics.json").unlink()  # its result.json still says ok
    assert json.loads((out / "runs" / "all-s0" / "result.json").read_text())["status"] == "ok"
    ablate.collect(out)
    row = next(r for r in _rows(out) if r["folder"] == "all-s0")
    assert row["status"] == "pending"
    line = next(t for t in (out / "table.md").read_text().splitlines() if t.startswith("| all |"))
    assert " 1/2 |" in line


def test_the_table_of_a_command_holds_its_planned_runs_only(done, tiny_world, tmp_path):
    """A run of another command in the same OUT (here seed 1, when --seeds 1 is asked) stays out of
    the table (it was averaged in: "2/2" seeds for one asked); a planned run not started is pending."""
    out = _copy_of(done, tmp_path)
    argv = _argv(tiny_world, out)
    argv[argv.index("--seeds") + 1] = "1"
    assert ablate.main(argv) == 0  # seed 0's runs are done: nothing to train
    assert {r["seed"] for r in _rows(out)} == {"0"}
    line = next(t for t in (out / "table.md").read_text().splitlines() if t.startswith("| all |"))
    assert " 1/1 |" in line
    ablate.collect(out)  # --collect: every folder of OUT, as documented
    assert {r["seed"] for r in _rows(out)} == {"0", "1"}
    ablate.collect(out, folders=["all-s0", "all-s5"])
    assert [(r["folder"], r["status"]) for r in _rows(out)] == [("all-s0", "ok"), ("all-s5", "pending")]


@pytest.mark.parametrize("flag,value,needle", [("--align", "7dof", "align 'scale' (now '7dof')"),
                                                ("--vo-lengths", "1,3", "vo_lengths [1, 2] (now [1, 3])")])
def test_finished_runs_evaluated_with_other_eval_options_are_not_reused(done, tiny_world, flag, value, needle, capsys):
    argv = _argv(tiny_world, done)
    if flag in argv:
        argv[argv.index(flag) + 1] = value
    else:
        argv += [flag, value]
    assert ablate.main(argv) == 2
    assert needle in capsys.readouterr().err


@pytest.mark.parametrize("edit,needle", [({"protocol": {"size": [32, 64]}}, "size [32, 64] (now ["),
                                         ({"tta": {"n": 4, "aug": "flip"}}, "tta {'n': 4, 'aug': 'flip'} (now None)")])
def test_runs_evaluated_again_by_hand_at_another_size_or_with_tta_are_not_reused(done, tiny_world, tmp_path, edit,
                                                                                   needle, capsys):
    import json

    out = _copy_of(done, tmp_path)
    path = out / "runs" / "all-s0" / "eval" / "metrics.json"
    metrics = json.loads(path.read_text())
    assert metrics["protocol"]["size"] == [64, 96]  # TINY's --size, recorded by eval
    for key, value in edit.items():
        metrics[key] = {**(metrics[key] or {}), **value}
    path.write_text(json.dumps(metrics))
    assert ablate.main(_argv(tiny_world, out)) == 2  # was reused: the protocol had no size, tta was not compared
    assert needle in capsys.readouterr().err


def test_threads_set_the_thread_count_of_in_process_runs(done, tiny_world, tmp_path, monkeypatch):
    import torch

    out = _copy_of(done, tmp_path)
    (out / "runs" / "all-s0" / "eval" / "metrics.json").unlink()  # one run to do
    seen = []
    monkeypatch.setattr(ablate, "run_job", lambda *a, **k: seen.append((torch.get_num_threads(), a[-1])) or
                        {"status": "failed", "error": "stop", "seconds": 0})
    before = torch.get_num_threads()
    torch.set_num_threads(2)  # not what --threads asks, whatever OMP_NUM_THREADS the test run has
    try:
        ablate.main(_argv(tiny_world, out, "--jobs", "1", "--threads", "1"))
    finally:
        torch.set_num_threads(before)
    assert seen == [(1, None)]  # in this process (threads None), with 1 thread


def test_a_resize_spanning_one_is_left_out_as_rzd_and_rzu():
    codes = ablate.preset_codes("void-completion")
    assert "RZD" in codes and "RZU" in codes and not any("+" in c for c in codes)
    assert ablate.parse_codes("RZD", "void-completion") == ["RZD"]  # was refused as not in the preset


def test_collect_names_a_run_file_of_the_wrong_structure(done, tmp_path):
    out = _copy_of(done, tmp_path)
    (out / "runs" / "all-s0" / "eval" / "metrics.json").write_text('{"depth": [1, 2]}')
    with pytest.raises(ValueError, match=r"all-s0: a run file there .* does not hold what it should"):
        ablate.collect(out)  # was an AttributeError from deep inside


def test_finished_runs_trained_on_other_data_are_not_reused(done, tiny_world, tmp_path, capsys):
    """--data was left out of the comparison: another world's command reused every run as it was."""
    import shutil

    other = Path(shutil.copytree(tiny_world, tmp_path / "other_world"))
    out = _copy_of(done, tmp_path)
    assert ablate.main(_argv(other, out)) == 2
    err = capsys.readouterr().err
    assert f"now {str(other)!r}" in err and "choose another --out" in err, err
    assert ablate.main(_argv(tiny_world / ".." / tiny_world.name, out)) == 0  # the same folder, spelled otherwise: reused
    capsys.readouterr()


def test_a_run_not_yet_evaluated_that_trained_past_steps_is_refused(done, tiny_world, tmp_path, capsys):
    """It was evaluated as it was (a resume trains no step) and tabled under --steps 1."""
    out = _copy_of(done, tmp_path)
    run = out / "runs" / "all-s0"
    (run / "eval" / "metrics.json").unlink()
    (run / "log.csv").write_text((run / "log.csv").read_text() + "\r\n".join(["2,0.5", "3,0.5", ""]).replace("\n", "\r\n"))
    assert ablate.main(_argv(tiny_world, out)) == 2
    err = capsys.readouterr().err
    assert "all-s0: steps 3 (now 1)" in err, err


@pytest.mark.parametrize("extra,needle", [(("--threads", "-3"), "--threads must be >= 1"),
                                          (("--threads", "0"), "--threads must be >= 1"),
                                          (("--eval-sequences", "seq_99"), "no scene folder seq_99"),
                                          (("--size", "32x96"), "size must be at least 64 on each side")])
def test_bad_runner_and_train_options_are_refused_before_any_run(tiny_world, tmp_path, capsys, extra, needle):
    """--threads -3 was a traceback and 0 the default; an unknown eval sequence failed every run after
    its training; a 32x96 size (a multiple of 32, under the decoder's 64) failed at the first forward."""
    out = tmp_path / "abl"
    with pytest.raises(SystemExit):
        ablate.main(_argv(tiny_world, out, *extra))  # a later --size replaces _argv's
    assert needle in capsys.readouterr().err and not out.exists()


def test_collect_names_the_folder_of_a_metric_that_is_not_a_number(done, tmp_path):
    out = _copy_of(done, tmp_path)
    metrics = out / "runs" / "all-s0" / "eval" / "metrics.json"
    m = json.loads(metrics.read_text())
    m["depth"]["abs_rel"] = "x"
    metrics.write_text(json.dumps(m))
    with pytest.raises(ValueError, match=r"all-s0: a run file there .*'x', not a number"):
        ablate.collect(out)  # was "could not convert string to float: 'x'", naming no file


def test_ctrl_c_stops_the_runs_at_once_and_a_rerun_goes_on(tiny_world, tmp_path, monkeypatch, capsys):
    """With --jobs 1 the runs trained in a pool thread and the pool's exit waited for every queued run,
    so a Ctrl-C stopped nothing; now the first interrupted run ends the command, and no run is
    recorded as failed."""
    from integrations.sc_depth import trainer

    calls = []

    def interrupted(opts):
        calls.append(opts.out)
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer, "train", interrupted)
    out = tmp_path / "abl"
    assert ablate.main(_argv(tiny_world, out)) == 130
    assert len(calls) == 1 and "interrupted: 0 of 6 runs done" in capsys.readouterr().err
    assert not list(out.glob("runs/*/result.json"))


def test_ctrl_c_with_parallel_jobs_stops_their_processes(tmp_path, monkeypatch):
    """--jobs 2: the running trainings are stopped and no queued one starts (they all ran before)."""
    import threading
    import time

    started = []
    ablate._INTERRUPTED.clear()

    class Child:
        def __init__(self):
            self.stopped = threading.Event()

        def terminate(self):
            self.stopped.set()

        def wait(self):
            self.stopped.wait(10)
            return -15 if self.stopped.is_set() else 0

    def popen(*a, **k):
        child = Child()
        started.append(child)
        return child

    folder = tmp_path / "run"
    folder.mkdir()
    monkeypatch.setattr(ablate.subprocess, "Popen", popen)
    errors = []

    def run():
        try:
            ablate._subprocess(folder, [], [], 1)
        except RuntimeError as e:
            errors.append(e)

    try:
        t = threading.Thread(target=run)
        t.start()
        while not started:
            time.sleep(0.01)
        ablate.stop_children()
        t.join(5)
        assert not t.is_alive() and started[0].stopped.is_set()
        assert len(errors) == 1 and "exited with -15" in str(errors[0])  # the stopped train's exit status
        with pytest.raises(RuntimeError, match="interrupted"):  # nothing starts after a Ctrl-C
            ablate._subprocess(folder, [], [], 1)
        assert len(started) == 1
    finally:
        ablate._INTERRUPTED.clear()


def test_trapped_uses_exactly_the_last_50_steps_the_mean_t_fwd_and_a_tenth(tmp_path):
    from integrations.sc_depth.stats import trapped

    def csv_of(rows: list[tuple[float, float]]) -> Path:
        path = tmp_path / f"w{len(list(tmp_path.iterdir()))}.csv"
        path.write_text("step,t_norm,t_fwd\n" + "".join(f"{i},{n},{f}\n" for i, (n, f) in enumerate(rows, 1)))
        return path

    blind = [(0.01, 0.0)] * 100
    # step -51 cancels step -50: only a window of exactly 50 sees mean t_fwd 0.06 / 50 = 0.0012 >= 0.001
    assert trapped(csv_of(blind + [(0.01, -0.06), (0.01, 0.06)] + [(0.01, 0.0)] * 49)) is False
    assert trapped(csv_of(blind + [(0.01, -0.06), (0.01, 0.06)] + [(0.01, 0.0)] * 48)) is True  # both inside
    # |mean t_fwd|, not mean |t_fwd|: steps that flip the order both ways average out
    assert trapped(csv_of([(0.01, 0.005), (0.01, -0.005)] * 30)) is True
    # the threshold is a tenth of t_norm
    assert trapped(csv_of([(0.01, 0.00099)] * 60)) is True
    assert trapped(csv_of([(0.01, 0.00101)] * 60)) is False


def test_a_later_call_in_the_same_process_runs_after_a_ctrl_c(done, tiny_world, tmp_path, monkeypatch):
    """The Ctrl-C flag is the module's: left set, every later --jobs > 1 call refused to start a run."""
    out = _copy_of(done, tmp_path)
    (out / "runs" / "all-s0" / "eval" / "metrics.json").unlink()  # one run to do
    seen = []
    monkeypatch.setattr(ablate, "_subprocess", lambda *a: seen.append(ablate._INTERRUPTED.is_set()))
    ablate.stop_children()  # as an earlier call's Ctrl-C left it
    ablate.main(_argv(tiny_world, out, "--jobs", "2"))
    assert seen == [False]
