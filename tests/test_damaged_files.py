"""Every file the command lines read, damaged three ways: truncated, empty, and of the wrong kind.

Each must end the command with one line on stderr that names the file, and a non-zero exit status,
never a traceback (a full disk or a copy cut short is an everyday event).
"""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from integrations.sc_depth.__main__ import main as cli

SIZE = "64x96"
TRAIN = ["--size", SIZE, "--batch-size", "1", "--steps", "1", "--val-every", "0", "--min-valid", "100",
         "--max-frames", "6", "--no-progress"]


@pytest.fixture
def data(tiny_world: Path, tmp_path: Path) -> Path:
    """A private copy of the tiny world, free to damage."""
    return Path(shutil.copytree(tiny_world, tmp_path / "world"))


@pytest.fixture(scope="module")
def run(tiny_world: Path, tmp_path_factory) -> Path:
    """A finished one-step run (its last.pt and config.json are the files to damage)."""
    out = tmp_path_factory.mktemp("run") / "r"
    assert cli(["train", "--data", str(tiny_world), "--out", str(out), *TRAIN]) == 0
    return out


def damage(path: Path, how: str, other: Path) -> None:
    """``truncated``: keep the first third; ``empty``: zero bytes; ``wrong``: another file's bytes."""
    if how == "truncated":
        path.write_bytes(path.read_bytes()[: max(len(path.read_bytes()) // 3, 1)])
    elif how == "empty":
        path.write_bytes(b"")
    else:
        path.write_bytes(other.read_bytes())


def one_line_naming(capsys, name: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and name in lines[0], err
    return lines[0]


HOWS = ("truncated", "empty", "wrong")


@pytest.mark.parametrize("how", HOWS)
@pytest.mark.parametrize("target, other", [
    ("train.txt", "seq_00/000000.jpg"),  # the split file
    ("seq_00/cam.txt", "seq_00/000000.jpg"),
    ("seq_00/poses.txt", "seq_00/000000.npy"),
    ("seq_00/000003.jpg", "seq_00/cam.txt"),  # an image in the middle of the sequence
])
def test_train_names_a_damaged_data_file(data, tmp_path, capsys, target, other, how):
    if target == "train.txt" and how == "truncated":
        (data / "train.txt").write_text("seq_0")  # the name cut short
    else:
        damage(data / target, how, data / other)
    status = cli(["train", "--data", str(data), "--out", str(tmp_path / "r"), *TRAIN, "--steps", "3"])
    assert status == 1
    one_line_naming(capsys, target.split("/")[-1])


@pytest.mark.parametrize("how", HOWS)
def test_eval_names_a_damaged_depth_map(data, run, tmp_path, capsys, how):
    target = data / "seq_02" / "000004.npy"  # test sequence: eval reads its ground truth
    damage(target, how, data / "seq_02" / "000004.jpg")
    status = cli(["eval", "--data", str(data), "--checkpoint", str(run / "last.pt"), "--out", str(tmp_path / "e"),
                  "--vo-lengths", "2,4"])
    assert status == 1
    one_line_naming(capsys, "000004.npy")


def test_a_missing_frame_is_named_as_such(data, tmp_path, capsys):
    (data / "seq_00" / "000005.jpg").unlink()
    (data / "seq_00" / "000005.npy").unlink()
    assert cli(["train", "--data", str(data), "--out", str(tmp_path / "r"), *TRAIN]) == 1
    line = one_line_naming(capsys, "000005.jpg")
    assert "missing" in line and "poses.txt" not in line


@pytest.mark.parametrize("how", HOWS)
def test_resume_and_eval_name_a_damaged_checkpoint(run, tmp_path, capsys, how, tiny_world):
    copy = Path(shutil.copytree(run, tmp_path / "copy"))
    damage(copy / "last.pt", how, copy / "config.json")
    assert cli(["train", "--data", str(tiny_world), "--out", str(copy), *TRAIN, "--steps", "2", "--resume"]) == 1
    one_line_naming(capsys, "last.pt")
    assert cli(["eval", "--data", str(tiny_world), "--checkpoint", str(copy / "last.pt"),
                "--out", str(tmp_path / "e"), "--vo-lengths", "2,4"]) == 1
    one_line_naming(capsys, "last.pt")


@pytest.mark.parametrize("how", HOWS)
def test_config_file_damage_is_named(run, tmp_path, capsys, how, tiny_world):
    config = tmp_path / "config.json"
    shutil.copy(run / "config.json", config)
    damage(config, how, run / "last.pt")
    with pytest.raises(SystemExit) as e:
        cli(["train", "--config", str(config), "--out", str(tmp_path / "r")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "config.json" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err  # one line, as for every other file (no usage block)


def test_config_gives_the_runs_options_as_defaults(run, tmp_path):
    from integrations.sc_depth.options import parse_train

    opts = parse_train(["--config", str(run / "config.json"), "--out", str(tmp_path / "new"), "--steps", "7"])
    assert opts.size == (64, 96) and opts.max_frames == 6 and opts.steps == 7  # the run's, then the flag's
    assert opts.out == str(tmp_path / "new") and not opts.resume


def test_a_switch_from_config_can_be_turned_back_on_the_command_line(run, tmp_path):
    """The switches were one-way store_true / store_false flags, so a config.json with
    channels_last on, or progress off, could not be undone ("flags given here win")."""
    import json

    from integrations.deepvo.options import parse_train as parse_deepvo
    from integrations.sc_depth.options import parse_train

    config = json.loads((run / "config.json").read_text())
    config.update(channels_last=True, align_corners=True, stacked_depth=True, progress=False)
    path = tmp_path / "config.json"
    path.write_text(json.dumps(config))
    out = ["--out", str(tmp_path / "new")]
    taken = parse_train(["--config", str(path), *out])
    assert taken.channels_last and taken.align_corners and taken.stacked_depth and not taken.progress
    back = parse_train(["--config", str(path), *out, "--no-channels-last", "--no-align-corners", "--no-stacked-depth",
                        "--progress"])
    assert not (back.channels_last or back.align_corners or back.stacked_depth) and back.progress
    assert not parse_train([*out, "--data", "d", "--no-progress"]).progress  # the old flag still works
    assert parse_deepvo(["--data", "d", *out, "--no-progress", "--progress"]).progress  # the last one wins


def test_a_config_from_before_augment_refs_keeps_augmented_refs(run, tmp_path):
    import json

    from integrations.sc_depth.options import parse_train

    old = json.loads((run / "config.json").read_text())
    del old["augment_refs"]  # written before the option existed: the refs were augmented then
    (tmp_path / "config.json").write_text(json.dumps(old))
    assert parse_train(["--config", str(tmp_path / "config.json"), "--out", str(tmp_path / "n")]).augment_refs
    assert not parse_train(["--data", old["data"], "--out", str(tmp_path / "m")]).augment_refs  # today's default


def test_run_log_readers_say_missing_empty_and_damaged(tmp_path):
    from integrations.sc_depth.runfiles import last_step, read_log
    from integrations.sc_depth.stats import trapped

    log = tmp_path / "log.csv"
    assert read_log(log) is None and last_step(log) is None and trapped(log) is None
    log.write_text("step,loss,t_fwd,t_norm\n")
    assert read_log(log) == [] and last_step(log) == 0 and trapped(log) is None
    log.write_text("step,loss,t_fwd,t_norm\n1,0.5,0.001,0.01\n2,0.4,0.0001,0.01\n")
    assert last_step(log) == 2 and trapped(log) is True  # |mean t_fwd| = 0.00055 < 0.1 * 0.01
    log.write_text("step,loss,t_fwd,t_norm\n1,0.5,0.001,0.01\n2,0.4")  # cut short mid-row: that row is left out
    assert trapped(log) is False  # from step 1 alone: 0.001 >= 0.1 * 0.01
    log.write_text("step,loss,t_fwd,t_norm\n1,0.5,0.001,0.01\n2,0.4,0.0001")  # cut after t_fwd: no t_norm
    assert trapped(log) is False
    log.write_bytes(b"step,loss,t_fwd,t_norm\r\n1,0.5,0.001,0.01\r\n2,0.4,0.0001,0.01\r")  # cut before its \n: whole
    assert last_step(log) == 2 and trapped(log) is True
    log.write_text("loss,t_fwd\n0.5,0.001\n")
    with pytest.raises(ValueError, match="no 'step' column"):
        trapped(log)
    log.write_text("step,loss\n1,0.5\nx,0.4\n")
    with pytest.raises(ValueError, match="damaged last row"):
        last_step(log)
    log.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    with pytest.raises(ValueError, match="log.csv"):
        read_log(log)


@pytest.mark.parametrize("text, message", [
    ("step,loss\n1,0.5\nx,0.4\n", "damaged log, cannot resume it"),  # a step that is not an integer
    ("loss\n0.5\n", "no 'step' column"),
    (b"\x89PNG\r\n\x1a\n\x00\x00", "not a CSV log"),
])
def test_resume_names_a_damaged_log(tmp_path, text, message):
    from integrations.sc_depth.runfiles import CsvLog

    log = tmp_path / "log.csv"
    log.write_bytes(text) if isinstance(text, bytes) else log.write_text(text)
    before = log.read_bytes()
    with pytest.raises(ValueError, match=message) as err:
        CsvLog(log, True, ["step", "loss"]).truncate_after(1)
    assert "log.csv" in str(err.value) and log.read_bytes() == before  # named, and left as it was


def test_resume_keeps_the_rows_up_to_the_checkpoint(tmp_path):
    from integrations.sc_depth.runfiles import CsvLog

    log = tmp_path / "log.csv"
    CsvLog(log, True, ["step", "loss"]).truncate_after(3)  # missing: started with its header
    assert log.read_text().splitlines() == ["step,loss"]
    log.write_text("step,loss\n1,0.5\n2,0.4\n3,0.3\n")
    CsvLog(log, True, ["step", "loss"]).truncate_after(2)
    assert log.read_text().splitlines() == ["step,loss", "1,0.5", "2,0.4"]


def test_a_row_cut_by_a_crash_is_not_kept(tmp_path):
    from integrations.sc_depth.runfiles import CsvLog, last_step

    log = tmp_path / "log.csv"
    log.write_text("step,loss\n1,0.5\n2,0.4\n1")  # the crash cut "13,0.3" inside its step: it read as step 1
    assert last_step(log) == 2
    CsvLog(log, True, ["step", "loss"]).truncate_after(2)
    assert log.read_text().splitlines() == ["step,loss", "1,0.5", "2,0.4"]
    log.write_text("step,loss\n1,0.5\n2,0.4\n3,0.2")  # cut inside its last value ("0.25")
    CsvLog(log, True, ["step", "loss"]).truncate_after(5)
    assert log.read_text().splitlines() == ["step,loss", "1,0.5", "2,0.4"]


# ------------------------------------------------------------------ damage of the right kind but the wrong contents


@pytest.mark.parametrize("change", ["other size", "missing", "nan"])
def test_eval_names_a_depth_map_that_does_not_fit(data, run, tmp_path, capsys, change):
    import numpy as np

    target = data / "seq_02" / "000004.npy"
    if change == "other size":  # batches stack the maps: a raw "stack expects each tensor to be equal size" before
        np.save(target, np.ones((32, 48), np.float32))
    elif change == "missing":  # silently no depth evaluation before
        target.unlink()
    else:
        d = np.load(target)
        d[3, 3] = np.nan
        np.save(target, d)
    status = cli(["eval", "--data", str(data), "--checkpoint", str(run / "last.pt"), "--out", str(tmp_path / "e"),
                  "--vo-lengths", "2,4"])
    assert status == 1
    line = one_line_naming(capsys, "000004.npy")
    assert {"other size": "32x48", "missing": "missing", "nan": "NaN"}[change] in line


@pytest.mark.parametrize("bad", [{"size": 5}, {"batch_size": None}, {"train_sequences": 3}, {"lr": "fast"},
                                 {"augment_refs": "yes"}, {"device": "tpu"}, {"aug": "wild"}, {"size": [65, 96]},
                                 {"num_layers": 34}])
def test_a_config_with_values_of_the_wrong_type_is_named(run, tmp_path, capsys, bad):
    import json

    config = json.loads((run / "config.json").read_text())
    config.update(bad)
    (tmp_path / "config.json").write_text(json.dumps(config))
    with pytest.raises(SystemExit) as e:
        cli(["train", "--config", str(tmp_path / "config.json"), "--out", str(tmp_path / "r")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "config.json" in err and repr(next(iter(bad))) in err and "Traceback" not in err


def test_a_checkpoint_with_the_right_keys_and_wrong_weights_is_named(run, tmp_path, capsys, tiny_world):
    import torch

    fake = tmp_path / "fake.pt"
    torch.save({"depth_net": {}, "pose_net": {}, "options": {}}, fake)
    assert cli(["eval", "--data", str(tiny_world), "--checkpoint", str(fake), "--out", str(tmp_path / "e"),
                "--vo-lengths", "2,4"]) == 1
    assert "do not fit" in one_line_naming(capsys, "fake.pt")


def test_eval_into_a_file_is_one_line(run, tmp_path, capsys, tiny_world):
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    assert cli(["eval", "--data", str(tiny_world), "--checkpoint", str(run / "last.pt"), "--out", str(afile),
                "--vo-lengths", "2,4"]) == 1
    one_line_naming(capsys, "afile")


def test_metrics_json_says_how_it_was_measured(run, tmp_path, tiny_world):
    import json

    assert cli(["eval", "--data", str(tiny_world), "--checkpoint", str(run / "last.pt"), "--out", str(tmp_path / "e"),
                "--vo-lengths", "2,4", "--align", "7dof"]) == 0
    from integrations.world.layout import read_split

    assert json.loads((tmp_path / "e" / "metrics.json").read_text())["protocol"] == {
        "align": "7dof", "garg_crop": False, "vo_lengths": [2, 4], "sequences": read_split(tiny_world, "test"),
        "size": [64, 96]}  # the run's training size, eval's default


def test_a_config_that_is_a_folder_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        cli(["train", "--config", str(tmp_path), "--out", str(tmp_path / "r")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert str(tmp_path) in err and "Traceback" not in err and len(err.splitlines()) == 1, err


def _damaged_inside(run: Path, tmp_path: Path, change) -> Path:
    """A copy of the run whose last.pt has every key, one of them damaged inside."""
    import torch

    copy = Path(shutil.copytree(run, tmp_path / "copy"))
    ckpt = torch.load(copy / "last.pt", weights_only=False)
    change(ckpt)
    torch.save(ckpt, copy / "last.pt")
    return copy


INSIDE = {  # each raised from inside the restore before (KeyError, AttributeError, TypeError, ValueError)
    "no torch_rng": lambda c: c.pop("torch_rng"),
    "no best_abs_rel": lambda c: c.pop("best_abs_rel"),
    "options a list": lambda c: c.__setitem__("options", [1, 2]),
    "aug_rng a string": lambda c: c.__setitem__("aug_rng", "x"),
    "step a string": lambda c: c.__setitem__("step", "abc"),
    "world_size a string": lambda c: c.__setitem__("world_size", "x"),
}


@pytest.mark.parametrize("name", INSIDE)
def test_resume_names_a_checkpoint_damaged_inside(run, tmp_path, capsys, tiny_world, name):
    copy = _damaged_inside(run, tmp_path, INSIDE[name])
    assert cli(["train", "--data", str(tiny_world), "--out", str(copy), *TRAIN, "--steps", "2", "--resume"]) == 1
    line = one_line_naming(capsys, str(copy / "last.pt"))
    assert any(w in line for w in ("cannot be restored", "entry is a", "not an SC-Depth run checkpoint")), line


@pytest.mark.parametrize("change, word", [(lambda c: c.__setitem__("options", [1]), "options"),
                                          (lambda c: c["options"].__setitem__("num_layers", "x"), "num_layers"),
                                          (lambda c: c["options"].__setitem__("size", "abc"), "size"),
                                          (lambda c: c["options"].__setitem__("size", [64.0, 96.0]), "size")])
def test_eval_names_a_checkpoint_whose_options_are_damaged(run, tmp_path, capsys, tiny_world, change, word):
    copy = _damaged_inside(run, tmp_path, change)
    assert cli(["eval", "--data", str(tiny_world), "--checkpoint", str(copy / "last.pt"), "--out", str(tmp_path / "e"),
                "--vo-lengths", "2,4"]) == 1
    assert word in one_line_naming(capsys, "last.pt")


def test_a_moved_run_folder_resumes(run, tmp_path, tiny_world):
    import csv

    moved = Path(shutil.copytree(run, tmp_path / "elsewhere"))
    assert cli(["train", "--data", str(tiny_world), "--out", str(moved), *TRAIN, "--steps", "2", "--resume"]) == 0
    with (run / "log.csv").open() as f:
        before = list(csv.DictReader(f))
    with (moved / "log.csv").open() as f:
        after = list(csv.DictReader(f))
    assert [r["step"] for r in after] == ["1", "2"] and after[0] == before[0]  # went on from step 1, not afresh


def test_every_eval_refuses_an_empty_test_split(data, run, tmp_path, capsys):
    from integrations.geometric_vo.__main__ import main as geometric_vo

    (data / "test.txt").write_text("\n")  # exited 0 with empty metrics before
    assert cli(["eval", "--data", str(data), "--checkpoint", str(run / "last.pt"), "--out", str(tmp_path / "e")]) == 1
    assert "lists no scene" in one_line_naming(capsys, "test.txt")
    assert geometric_vo(["eval", "--data", str(data), "--out", str(tmp_path / "g")]) == 1
    assert "lists no scene" in one_line_naming(capsys, "test.txt")


def test_a_damaged_png_is_named_before_libpng_speaks(tmp_path, capfd):
    import cv2
    import numpy as np

    from integrations.world.layout import load_image

    ok, buf = cv2.imencode(".png", np.random.default_rng(0).integers(0, 255, (32, 32, 3), dtype=np.uint8))
    good = bytes(buf.tobytes())
    (tmp_path / "ok.png").write_bytes(good)
    assert load_image(tmp_path / "ok.png").shape == (32, 32, 3)
    bad = bytearray(good)
    bad[60:80] = bytes(20)  # inside the image data: its chunk's CRC no longer matches
    for name, data in (("crc.png", bytes(bad)), ("cut.png", good[:100]), ("noend.png", good[:-12])):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ValueError, match=name):
            load_image(tmp_path / name)
    assert capfd.readouterr().err == ""  # libpng printed "libpng error: ..." lines before


def test_the_depth_map_of_another_size_is_the_one_named(data, run, tmp_path, capsys):
    import numpy as np

    target = data / "seq_02" / "000000.npy"  # the first map: the others were blamed before
    np.save(target, np.ones((32, 48), np.float32))
    assert cli(["eval", "--data", str(data), "--checkpoint", str(run / "last.pt"), "--out", str(tmp_path / "e"),
                "--vo-lengths", "2,4"]) == 1
    assert f"{target} is 32x48" in one_line_naming(capsys, "000000.npy")


def test_a_worker_error_is_the_readers_line_without_the_workers_traceback(data, tmp_path, capsys):
    (data / "seq_00" / "000003.jpg").write_bytes(b"")
    status = cli(["train", "--data", str(data), "--out", str(tmp_path / "r"), *TRAIN, "--steps", "3", "--workers", "1"])
    assert status == 1
    line = one_line_naming(capsys, "000003.jpg")
    assert "Original Traceback" not in line and "empty" in line


@pytest.mark.parametrize("lengths", [",", "", "10,0", "-5"])
def test_vo_lengths_must_name_a_positive_length(lengths, capsys):
    """Before, an empty list ran the whole evaluation and only warned that no segment fitted."""
    from integrations.sc_depth import ablate
    from integrations.sc_depth.evaluate import build_parser

    for parse in (build_parser().parse_args, ablate.build_parser().parse_known_args):
        with pytest.raises(SystemExit) as stop:
            parse(["--data", "d", "--checkpoint", "c", "--out", "o", "--vo-lengths", lengths])
        assert stop.value.code == 2 and "positive integers" in capsys.readouterr().err
    assert build_parser().parse_args(["--data", "d", "--checkpoint", "c", "--out", "o",
                                      "--vo-lengths", "5, 10"]).vo_lengths == (5, 10)


def _edited(run: Path, dst: Path, edit) -> Path:
    """A copy of the run folder whose last.pt went through ``edit(checkpoint dict)``."""
    import torch

    copy = Path(shutil.copytree(run, dst))
    ckpt = torch.load(copy / "last.pt", weights_only=False)
    edit(ckpt)
    torch.save(ckpt, copy / "last.pt")
    return copy


def _short_moment(ckpt: dict) -> None:
    import torch

    state = ckpt["optimizer"]["state"][next(iter(ckpt["optimizer"]["state"]))]
    state["exp_avg"] = torch.zeros(3)


@pytest.mark.parametrize("edit, needle", [
    (_short_moment, "its optimizer state does not fit this run"),  # was a glibc abort inside the fused Adam
    (lambda c: c.update(skips={"in_a_row": "abc"}), "its 'skips' entry: invalid literal"),  # was unnamed
    (lambda c: c.update(options="abc"), "its 'options' entry is a str"),
])
def test_resume_names_a_damaged_entry_of_last_pt(run, tmp_path, capsys, tiny_world, edit, needle):
    copy = _edited(run, tmp_path / "copy", edit)
    assert cli(["train", "--data", str(tiny_world), "--out", str(copy), *TRAIN, "--steps", "2", "--resume"]) == 1
    assert needle in one_line_naming(capsys, str(copy / "last.pt"))


@pytest.mark.parametrize("edit, needle", [
    (lambda c: c.update(options="abc"), "its 'options' entry is a str"),  # was an AttributeError traceback
    (lambda c: c.update(options={"num_layers": "x"}), "num_layers 'x', not 18 or 50"),
])
def test_init_and_export_name_a_checkpoint_with_damaged_options(run, tmp_path, capsys, tiny_world, edit, needle):
    copy = _edited(run, tmp_path / "copy", edit)
    assert cli(["train", "--data", str(tiny_world), "--out", str(tmp_path / "r"), *TRAIN, "--init", str(copy)]) == 1
    assert needle in one_line_naming(capsys, str(copy / "last.pt"))
    assert cli(["export", "--checkpoint", str(copy), "--out", str(tmp_path / "x.pt")]) == 1
    assert needle in one_line_naming(capsys, str(copy / "last.pt"))


def test_export_names_what_is_wrong_in_one_line(run, tmp_path, capsys):
    import torch

    assert cli(["export", "--checkpoint", str(run), "--out", str(tmp_path / "e.pt")]) == 0
    capsys.readouterr()
    assert cli(["export", "--checkpoint", str(tmp_path / "e.pt"), "--out", str(tmp_path / "f.pt")]) == 1
    assert "already an export file" in one_line_naming(capsys, "e.pt")
    assert cli(["export", "--checkpoint", str(run), "--out", str(tmp_path / "e.pt"), "--shrink"]) == 1
    assert "needs a filter-pruned run" in one_line_naming(capsys, "last.pt")
    assert cli(["export", "--checkpoint", str(run), "--out", str(tmp_path)]) == 1  # was IsADirectoryError
    assert "is a folder" in one_line_naming(capsys, str(tmp_path))
    before = (run / "last.pt").read_bytes()
    assert cli(["export", "--checkpoint", str(run), "--out", str(run / "." / "last.pt")]) == 1  # was: replaced it
    assert "is the checkpoint it exports" in one_line_naming(capsys, "last.pt")
    assert (run / "last.pt").read_bytes() == before
    swapped = _edited(run, tmp_path / "swapped", lambda c: c.update(depth_net=c["pose_net"]))
    assert cli(["export", "--checkpoint", str(swapped), "--out", str(tmp_path / "g.pt")]) == 1  # was load_state_dict's
    assert "'depth_net' weights do not fit" in one_line_naming(capsys, "last.pt")
    assert torch.load(tmp_path / "e.pt", weights_only=False)["format"] == "sc_depth-export-1"


def test_eval_on_cuda_without_a_gpu_is_one_line(run, tmp_path, capsys, tiny_world):
    import torch

    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    assert cli(["eval", "--data", str(tiny_world), "--checkpoint", str(run), "--out", str(tmp_path / "e"),
                "--device", "cuda"]) == 1  # was: AssertionError "Torch not compiled with CUDA enabled"
    assert "no CUDA device" in one_line_naming(capsys, "--device cuda")


def test_a_non_finite_pose_names_its_line(data, tmp_path, capsys):
    poses = data / "seq_00" / "poses.txt"
    lines = poses.read_text().splitlines()
    lines[1] = " ".join(["nan"] + lines[1].split()[1:])
    poses.write_text("\n".join(lines) + "\n")
    assert cli(["train", "--data", str(data), "--out", str(tmp_path / "r"), *TRAIN]) == 1
    assert "line 2 holds a value that is not finite" in one_line_naming(capsys, "poses.txt")  # was "got 12 a line"


def test_an_image_saved_as_a_depth_map_is_called_what_it_is(data, run, tmp_path, capsys):
    target = data / "seq_02" / "000004.npy"
    target.write_bytes((data / "seq_02" / "000004.jpg").read_bytes())
    assert cli(["eval", "--data", str(data), "--checkpoint", str(run / "last.pt"), "--out", str(tmp_path / "e"),
                "--vo-lengths", "2,4"]) == 1
    line = one_line_naming(capsys, "000004.npy")
    assert "not a .npy array (a file that starts with b'\\xff\\xd8" in line and "pickled" not in line, line


def test_a_resume_past_steps_says_there_is_nothing_to_train(run, tmp_path, capsys, tiny_world):
    copy = Path(shutil.copytree(run, tmp_path / "copy"))
    before = (copy / "log.csv").read_text()
    assert cli(["train", "--data", str(tiny_world), "--out", str(copy), *TRAIN, "--resume"]) == 0
    assert "already at step 1 of --steps 1: nothing to train" in capsys.readouterr().err
    assert (copy / "log.csv").read_text() == before


def test_a_frame_of_another_size_is_named(data, run, tmp_path, capsys):
    import cv2

    target = data / "seq_00" / "000003.jpg"
    image = cv2.imread(str(target))
    cv2.imwrite(str(target), cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2)))
    assert cli(["train", "--data", str(data), "--out", str(tmp_path / "r"), *TRAIN, "--steps", "3"]) == 1
    assert "but the sequence's first frame 000000.jpg is" in one_line_naming(capsys, "000003.jpg")  # was trained on
    target = data / "seq_02" / "000004.jpg"  # the test sequence, evaluated frame by frame
    image = cv2.imread(str(target))
    cv2.imwrite(str(target), cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2)))
    assert cli(["eval", "--data", str(data), "--checkpoint", str(run / "last.pt"), "--out", str(tmp_path / "e"),
                "--vo-lengths", "2,4"]) == 1
    assert "but the sequence's first frame 000000.jpg is" in one_line_naming(capsys, "000004.jpg")


def _write_npy(path: Path, array) -> None:
    import numpy as np

    with open(path, "wb") as f:  # keeps the name (np.save would add .npy to a name without it)
        np.save(f, np.asarray(array))


@pytest.mark.parametrize("damage_it, needle, named", [
    (lambda d: (d / "seq_00" / "cam.txt").write_text("130 130 110\n123 123 29.5\n0 0 1\n"), "cam.txt is not an intrinsics",
     "seq_00/cam.txt"),
    (lambda d: (d / "train.txt").write_text("seq_00\nseq_00\n"), "lists seq_00 more than once", "train.txt"),
    (lambda d: ((d / "seq_00" / "poses.txt").unlink(), (d / "seq_00" / "poses.txt").mkdir()),
     "poses.txt is not a readable file", "seq_00/poses.txt"),
    (lambda d: (d / "seq_00" / "000000.jpg").unlink(), "frame 000000 is missing (its depth map 000000.npy is there)",
     "seq_00"),
    (lambda d: _write_npy(d / "seq_01" / "000000.npy", [[1, 2], [3, 4]]), "must be a float array of metres",
     "seq_01/000000.npy"),
    (lambda d: _write_npy(d / "seq_01" / "000000.npy", -__import__("numpy").ones((64, 224), "float32")),
     "holds negative values", "seq_01/000000.npy"),  # the validation sequence's maps (training reads no depth)
    (lambda d: [_write_npy(p, __import__("numpy").ones((224, 64), "float32")) for p in (d / "seq_01").glob("*.npy")],
     "its depth maps are 224x64, a shape its 64x224 frames do not have", "seq_01"),
])
def test_data_that_a_reader_used_to_accept_or_misname(data, tmp_path, capsys, damage_it, needle, named):
    """A review's cases: a singular K, a split naming a sequence twice, poses.txt a folder, a missing first
    frame (blamed on poses.txt's line count), integer or negative depth, depth maps of another shape."""
    damage_it(data)
    status = cli(["train", "--data", str(data), "--out", str(tmp_path / "r"), *TRAIN, "--val-every", "1"])
    assert status == 1
    assert needle in one_line_naming(capsys, str(data / named))


def test_a_split_file_with_a_byte_order_mark_is_read(data, tmp_path):
    (data / "train.txt").write_bytes(b"\xef\xbb\xbf" + (data / "train.txt").read_bytes())
    assert cli(["train", "--data", str(data), "--out", str(tmp_path / "r"), *TRAIN]) == 0


def test_a_jpeg_with_data_after_its_end_marker_is_read_and_a_cut_one_is_not(data):
    """A motion photo appends a video after the image: it decodes as it is (it was refused as
    truncated, since only the last 64 bytes were searched for the marker)."""
    from integrations.world.layout import load_image

    frame = data / "seq_00" / "000003.jpg"
    plain = load_image(frame)
    raw = frame.read_bytes()
    frame.write_bytes(raw + bytes(range(256)) * 4)
    assert (load_image(frame) == plain).all()
    frame.write_bytes(raw[: len(raw) * 2 // 3])
    with pytest.raises(ValueError, match="truncated JPEG"):
        load_image(frame)


def test_atomic_write_syncs_the_whole_temp_file_before_the_rename(tmp_path, monkeypatch):
    import os

    import integrations.sc_depth.runfiles as rf

    events = []
    real_replace = os.replace
    monkeypatch.setenv("AUGUNDO_FSYNC", "1")
    monkeypatch.setattr(rf.os, "fsync", lambda fd: events.append(("fsync", os.fstat(fd).st_size)))
    monkeypatch.setattr(rf.os, "replace", lambda a, b: (events.append(("replace", Path(a).name)), real_replace(a, b)))
    target = tmp_path / "f.bin"
    target.write_bytes(b"old")
    rf.atomic_write(target, lambda f: f.write(b"x" * 100))
    assert events[0] == ("fsync", 100)  # the temp file, flushed and whole, is on disk first...
    assert events[1] == ("replace", "f.bin.tmp")  # ...then it replaces the target...
    assert events[2][0] == "fsync" and len(events) == 3  # ...then the folder's entry
    assert target.read_bytes() == b"x" * 100 and not list(tmp_path.glob("*.tmp"))


def test_same_option_compares_paths_resolved(tmp_path, monkeypatch):
    from integrations.sc_depth.runfiles import same_option

    (tmp_path / "world").mkdir()
    monkeypatch.chdir(tmp_path)
    stored = str((tmp_path / "world").resolve())  # as config.json / last.pt keep it
    for spelled in ("world", "./world/", f"{tmp_path}/world/../world"):
        assert same_option("data", stored, spelled), spelled
        assert same_option("init", spelled, stored), spelled
    assert not same_option("data", stored, "other")
    assert not same_option("out", stored, "world")  # not a path option: compared as stored


def test_a_checkpoint_cut_at_any_length_is_one_value_error(tmp_path):
    """Cut between about 4 and 20 KB, torch.load raised an OSError (Invalid argument) that no reader
    caught: DeepVO's and SC-Depth's eval and --resume printed a traceback."""
    import torch

    from integrations.sc_depth.runfiles import read_checkpoint

    full = tmp_path / "full.pt"
    torch.save({"depth_net": {"w": torch.randn(1000, 100)}, "step": 3}, full)
    data = full.read_bytes()
    for n in range(100, 30000, 257):
        (tmp_path / "cut.pt").write_bytes(data[:n])
        with pytest.raises(ValueError, match=r"cut\.pt: damaged or not a PyTorch checkpoint"):
            read_checkpoint(tmp_path / "cut.pt")
    torch.save([1, 2], tmp_path / "list.pt")
    with pytest.raises(ValueError, match=r"list\.pt: not an SC-Depth run checkpoint \(needs depth_net; holds a list"):
        read_checkpoint(tmp_path / "list.pt")


def test_ctrl_c_in_a_cli_is_one_line(capsys):
    from integrations.sc_depth.cli import user_errors_as_one_line

    def interrupted():
        raise KeyboardInterrupt

    assert user_errors_as_one_line(interrupted) == 130
    assert capsys.readouterr().err == "interrupted\n"


def test_the_world_under_a_file_is_one_line(tmp_path, capsys):
    from integrations.world.dataset import main as world_main

    (tmp_path / "afile").write_text("x")
    assert world_main(["--out", str(tmp_path / "afile" / "sub"), "--sequences", "1", "--frames", "3", "--size", "32x96",
                       "--no-progress"]) == 1  # was a FileExistsError traceback
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "afile" in err and err.startswith("python -m integrations.world: error"), err


def _status(call) -> int:
    """A CLI's exit status, whether it returns it or exits through argparse."""
    try:
        return call()
    except SystemExit as e:
        return e.code


@pytest.mark.parametrize("command", ["train", "deepvo", "ablate", "prune_study", "vo_baselines", "eval", "export"])
def test_an_out_in_or_under_a_file_is_one_line_naming_it(command, run, tiny_world, tmp_path, capsys):
    """Each of these met the file only at its mkdir and printed '[Errno 17] File exists' (or 20,
    'Not a directory', from ablate after its first run's training)."""
    from conftest import load_example

    afile = tmp_path / "afile"
    afile.write_text("x")
    out = str(afile if command in ("train", "deepvo", "eval") else afile / "sub")
    data = ["--data", str(tiny_world)]
    calls = {
        "train": lambda: cli(["train", *data, "--out", out, *TRAIN]),
        "deepvo": lambda: __import__("integrations.deepvo.__main__", fromlist=["main"]).main(
            ["train", *data, "--out", out, "--steps", "1"]),
        "ablate": lambda: cli(["ablate", *data, "--out", out, "--steps", "1", "--size", SIZE]),
        "prune_study": lambda: load_example("prune_study").main([*data, "--out", out]),
        "vo_baselines": lambda: load_example("vo_baselines").main([*data, "--out", out, "--steps", "1"]),
        "eval": lambda: cli(["eval", *data, "--checkpoint", str(run), "--out", out]),
        "export": lambda: cli(["export", "--checkpoint", str(run), "--out", str(afile / "x.pt")]),
    }
    assert _status(calls[command]) in (1, 2)
    err = capsys.readouterr().err.strip().splitlines()
    assert f"{afile} is a file, not a folder" in err[-1] and "Errno" not in err[-1], err
    assert not any("Traceback" in line for line in err)
