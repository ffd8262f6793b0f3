"""The examples that teach an API must run."""
from __future__ import annotations

import csv
import math
import os
import subprocess
from pathlib import Path

import pytest
from conftest import load_example

ROOT = Path(__file__).resolve().parents[1]


def test_plug_into_sc_depth_runs_and_masks_the_loss(capsys):
    assert load_example("plug_into_sc_depth").main([]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith(f"step {i + 1}:") for i, line in enumerate(lines))
    values = dict(zip(lines[0].split()[2::2], map(float, lines[0].split()[3::2])))
    assert math.isfinite(values["loss"]) and 0 < values["photo_frac"] < 1


def test_demo_steps_fit_the_budget():
    demo = load_example("demo")
    assert demo.steps_for_budget(3.0, 11.0) == 100  # 660 s / (2 modes x 3.3 s), a multiple of 10
    assert demo.steps_for_budget(0.5, 11.0) == 600
    assert demo.steps_for_budget(60.0, 11.0) == demo.STEP_RANGE[0]
    assert demo.steps_for_budget(1e-4, 11.0) == demo.STEP_RANGE[1]


def test_demo_runs_end_to_end_and_chooses_its_steps(tiny_world, tmp_path, monkeypatch, capsys):
    demo = load_example("demo")
    timed = []
    monkeypatch.setattr(demo, "STEP_RANGE", (2, 5000))
    real = demo.time_a_step
    monkeypatch.setattr(demo, "time_a_step", lambda opts: timed.append(real(opts, timed=1)) or 1e3)
    assert demo.main(["--minutes", "1", "--size", "64x96", "--max-frames", "10", "--out", str(tmp_path / "demo"),
                      "--data", str(tiny_world)]) == 0
    assert len(timed) == 1 and timed[0] > 0  # one calibration, really timed
    summary = (tmp_path / "demo" / "summary.md").read_text()
    assert "2 steps" in summary and "The fewest steps the demo runs: at 1000.00 s a step" in summary  # 1e3 s: over budget
    assert "| standard |" in summary and "| augundo |" in summary
    # a sequence without a segment of the VO lengths has an error entry, not metrics: "n/a", no KeyError
    assert demo._odometry_cell({"odometry": {"seq_09": {"error": "too short"}}}, "t_rel") == "n/a"
    assert demo._odometry_cell({"odometry": {"a": {"t_rel": 2.0}, "b": {"error": "x"}}}, "t_rel") == "2.00"


def test_demo_with_too_few_frames_for_a_batch_is_one_line(tiny_world, tmp_path, capsys):
    demo = load_example("demo")
    assert demo.main(["--steps", "1", "--size", "64x96", "--max-frames", "4", "--out", str(tmp_path / "demo"),
                      "--data", str(tiny_world)]) == 1  # was a traceback out of train()
    captured = capsys.readouterr()
    assert "(4 frames)" in captured.out and "error: --data" in captured.err and "--batch-size 4" in captured.err


def test_demo_summary_survives_a_test_sequence_without_depth(tmp_path):
    import types

    demo = load_example("demo")
    args = types.SimpleNamespace(max_frames=10, frames_used=10, steps=2, size=(64, 96), seed=0, minutes=1.0, seconds_per_step=None)
    results = {"standard": {"depth": {}, "odometry": {"seq_02": {"error": "too short"}}},
               "augundo": {"depth": {"abs_rel": 0.3, "a1": 0.5}, "odometry": {"seq_02": {"t_rel": 9.0, "r_rel": 1.0}}}}
    text = demo.write_summary(tmp_path, results, args, "seq_00", 60.0)  # was a KeyError on 'abs_rel'
    assert "| standard | n/a | n/a | n/a | n/a |" in text and "| augundo | 0.3000 | 0.5000 | 9.00 | 1.00 |" in text
    slow = types.SimpleNamespace(**{**vars(args), "steps": demo.STEP_RANGE[0], "seconds_per_step": 11.7, "minutes": 11.0})
    assert "The fewest steps the demo runs: at 11.70 s a step" in demo.write_summary(tmp_path, results, slow, "seq_00", 60.0)
    fits = types.SimpleNamespace(**{**vars(args), "steps": 100, "seconds_per_step": 3.0, "minutes": 11.0})
    assert "Steps chosen to fit 11 minutes" in demo.write_summary(tmp_path, results, fits, "seq_00", 60.0)


@pytest.mark.slow
@pytest.mark.parametrize("script, ablation", [("prune_study_gpu.sh", False), ("ablation_gpu.sh", True)])
def test_the_gpu_scripts_run_on_the_cpu_at_tiny_scale(script, ablation, tiny_world, tmp_path):
    """No GPU has been lent to this project yet: the scripts' own code paths run here, on the CPU, at a
    tiny scale (about 6 and 2 minutes on 2 cores), so that a first GPU run does not fail on a typo."""
    out = tmp_path / "out"
    env = {**os.environ, "DATA": str(tiny_world), "DEVICE": "cpu", "SIZE": "64x96", "SEEDS": "1" if ablation else "0",
           "DENSE": "2", "ADMM": "2", "FT": "2", "VAL_EVERY": "2", "CKPT_EVERY": "2", "VO_LENGTHS": "1,2",
           "STEPS": "2", "JOBS": "2", "THREADS": "2", "LIMIT": "600"}
    env["COPY_TO"] = str(tmp_path / "copied")  # the small result files, copied
    env.pop("PY", None)  # the scripts' own choice: .venv/bin/python here, python3 where there is none
    proc = subprocess.run(["bash", str(ROOT / "examples" / script), str(out)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "| " in (out / "table.md").read_text()
    assert (tmp_path / "copied" / "table.md").read_text() == (out / "table.md").read_text()
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == (4 if ablation else 10)  # all / standard / naive / none; 2 augs x 5 methods
    assert all(math.isfinite(float(r["abs_rel"])) for r in rows), rows
    if ablation:  # ablation_gpu.sh reports ablate's exit status and collects whatever finished
        assert all(r["status"] == "ok" for r in rows), rows


@pytest.mark.parametrize("example", ["vo_baselines", "prune_study"])
def test_the_studies_help_shows_defaults_as_their_flags_take_them(example):
    text = " ".join(load_example(example).build_parser().format_help().split())
    assert "default: (" not in text and "default: [" not in text  # lists as a,b
    assert not any(f"default: {h},{w}" in text for h, w in ((64, 224), (128, 416)))  # sizes as HxW
    if example == "vo_baselines":
        assert "(default: 64x224)" in text


@pytest.mark.parametrize("example, picture", [("roundtrip", "roundtrip.png"), ("ablation_preset", "ablation.png")])
def test_the_picture_examples_take_help_and_out(example, picture, tmp_path, capsys, monkeypatch):
    """--help prints and writes nothing (it used to run the example into the source tree)."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "examples"))  # their _common
    module = load_example(example)
    with pytest.raises(SystemExit) as info:
        module.main(["--help"])
    assert info.value.code == 0 and "--out" in capsys.readouterr().out
    module.main(["--out", str(tmp_path / "pics")])
    assert (tmp_path / "pics" / picture).stat().st_size > 10_000


def test_the_wrap_example_runs_and_takes_help(capsys, monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "examples"))  # its _common
    module = load_example("wrap_dataloader")
    with pytest.raises(SystemExit) as info:
        module.main(["--help"])  # printed and stopped (it used to run the whole example on any argument)
    assert info.value.code == 0 and "usage:" in capsys.readouterr().out
    assert module.main([]) == 0
    out = capsys.readouterr().out
    assert "batch 0:" in out and "grad reaches the prediction: True" in out
