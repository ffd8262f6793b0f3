"""The integrations' Python API checks what their command lines check (from a review that used it
from Python): options built in code, device names, stacked tensors where lists are expected, the
evaluators' arguments, the geometric VO's frames and K, the world's integer arguments."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from integrations.sc_depth.options import TrainOptions

TRAIN = dict(size=(64, 96), batch_size=1, steps=1, val_every=0, min_valid=100, max_frames=6, progress=False)


@pytest.fixture(scope="module")
def run(tiny_world: Path, tmp_path_factory) -> Path:
    from integrations.sc_depth.trainer import train

    return train(TrainOptions(data=str(tiny_world), out=str(tmp_path_factory.mktemp("api") / "r"), **TRAIN))


@pytest.mark.parametrize("bad, message", [
    (dict(prune="irregular", sparsity=1.5, steps=3, admm_steps=1, finetune_steps=1), "--sparsity must be in [0, 1)"),
    (dict(steps=-1), "--steps must be >= 1, got -1"),  # returned a run folder with nothing trained
    (dict(num_scales=5), "--num-scales must be <= 4"),  # trained, and wrote 5 into config.json
    (dict(batch_size=0), "--batch-size must be >= 1"),  # ZeroDivisionError
    (dict(aug="bogus"), "option 'aug' must be one of none, standard, naive, augundo"),  # after writing the logs
    (dict(lr=float("nan")), "--lr must be a finite number"),
    (dict(device=torch.device("cpu")), "option 'device' must be a string"),  # not JSON serialisable
    (dict(size=(32, 96)), "at least 64"),
])
def test_sc_depth_train_from_python_checks_the_options_first(bad, message, tiny_world, tmp_path):
    from integrations.sc_depth.trainer import train

    out = tmp_path / "r"
    with pytest.raises(ValueError, match="train options: .*" + message.replace("[", r"\[").replace("(", r"\(")
                       .replace(")", r"\)")):
        train(TrainOptions(data=str(tiny_world), out=str(out), **{**TRAIN, **bad}))
    assert not out.exists()  # before anything was written


def test_deepvo_train_from_python_checks_the_options_first(tiny_world, tmp_path):
    from integrations.deepvo.options import DeepVOOptions
    from integrations.deepvo.trainer import train

    with pytest.raises(ValueError, match="--min-length 9 must be <= --max-length 3"):  # torch's random_ error
        train(DeepVOOptions(data=str(tiny_world), out=str(tmp_path / "d"), min_length=9, max_length=3))
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("name", ["gpu", "mps", "cuda:x", 0])
def test_a_device_name_that_is_not_cpu_or_cuda_is_refused(name):
    """device_for returned the CPU for any name but exactly "cuda" ("cuda:0" too, silently)."""
    from integrations.sc_depth.distributed import device_for

    with pytest.raises(ValueError, match="device must be 'cpu', 'cuda' or 'cuda:N'"):
        device_for(name, 0)
    assert device_for(torch.device("cpu"), 0) == torch.device("cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="--device cuda:0: no CUDA device"):
            device_for("cuda:0", 0)


def test_the_loss_refuses_a_stack_where_it_wants_one_entry_per_reference():
    """A (B, 2, ...) stack was iterated over its batch axis: at B = 2 every shape check passed and
    the loss mixed samples and frames."""
    from integrations.sc_depth.model.losses import total_loss

    b, h, w = 2, 32, 48
    tgt, refs = torch.rand(b, 3, h, w), torch.rand(b, 2, 3, h, w)
    depth, ref_depths = torch.rand(b, 1, h, w) + 1, torch.rand(b, 2, 1, h, w) + 1
    poses = torch.zeros(b, 2, 6)
    k = torch.tensor([[40.0, 0, 24], [0, 40.0, 16], [0, 0, 1]]).repeat(b, 1, 1)
    with pytest.raises(TypeError, match=r"`ref_imgs` must be a list .* list\(x.unbind\(1\)\)"):
        total_loss(tgt, refs, depth, ref_depths, poses, poses, k, min_valid=10)
    with pytest.raises(TypeError, match="`ref_depths` must be a list"):
        total_loss(tgt, list(refs.unbind(1)), depth, ref_depths, poses, poses, k, min_valid=10)
    as_lists = [list(x.unbind(1)) for x in (refs, ref_depths, poses)]
    loss, _ = total_loss(tgt, as_lists[0], depth, as_lists[1], as_lists[2], as_lists[2], k, min_valid=10)
    assert torch.isfinite(loss)


def test_evaluate_checks_its_arguments_before_any_work(run, tiny_world, tmp_path, monkeypatch):
    import integrations.sc_depth.evaluate as ev

    monkeypatch.setattr(ev, "load_networks", lambda *a: pytest.fail("loaded before the check"))
    for kw, message in ((dict(vo_lengths="2,4"), "vo_lengths must be a sequence"),  # int(",") after inference
                        (dict(vo_lengths=(2, 0)), "positive integers"),
                        (dict(tta=-3), "tta must be an integer >= 0"),  # was taken as no TTA
                        (dict(picture_frames=-1), "picture_frames must be an integer >= 0")):
        with pytest.raises(ValueError, match=message):
            ev.evaluate(tiny_world, run, tmp_path / "e", **kw)


def test_evaluate_with_no_pictures(run, tiny_world, tmp_path):
    """picture_frames=0 failed in numpy's stack after every prediction had run."""
    from integrations.sc_depth.evaluate import evaluate

    result = evaluate(tiny_world, run, tmp_path / "e", vo_lengths=(2, 4), picture_frames=0)
    assert "abs_rel" in result["depth"] and not list((tmp_path / "e").glob("depth_*.png"))


def test_vo_evaluators_refuse_an_unknown_alignment_before_any_inference(tiny_world, tmp_path, monkeypatch):
    """DeepVO's recorded "align must be one of" as every sequence's error, after the inference."""
    import integrations.deepvo.evaluate as dev
    import integrations.geometric_vo.evaluate as gev

    monkeypatch.setattr(dev, "load_network", lambda *a: pytest.fail("loaded before the check"))
    monkeypatch.setattr(gev, "run_sequence", lambda *a, **k: pytest.fail("tracked before the check"))
    with pytest.raises(ValueError, match="aligns must be one or more of"):
        dev.evaluate(tiny_world, tmp_path / "nothing", tmp_path / "e", vo_lengths=(2, 4), aligns=("scal", "7dof"))
    with pytest.raises(ValueError, match="aligns must be one or more of"):
        gev.evaluate(tiny_world, tmp_path / "g", vo_lengths=(2, 4), aligns=("scale", "8dof"))
    with pytest.raises(ValueError, match="vo_lengths must be"):
        gev.evaluate(tiny_world, tmp_path / "g", vo_lengths="2,4")


def test_the_geometric_vo_refuses_float_frames_a_bad_k_and_frames_of_two_sizes():
    """Float frames in [0, 1] became 0/1 (every pair "few_features", a trajectory of identities), and
    a 3x4 K became "no_essential" for every pair."""
    from integrations.geometric_vo.vo import run_sequence

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (64, 96, 3), dtype=np.uint8) for _ in range(3)]
    k = np.array([[50.0, 0, 48], [0, 50.0, 32], [0, 0, 1]])
    with pytest.raises(TypeError, match="image must be uint8"):
        run_sequence([f.astype(np.float32) / 255 for f in frames], k)
    for bad in (np.hstack([k, np.zeros((3, 1))]), k.T, np.zeros((3, 3))):
        with pytest.raises(ValueError, match="K must be a 3x3 camera matrix"):
            run_sequence(frames, bad)
    with pytest.raises(ValueError, match="frame 2 is .*a sequence's frames share one size"):
        run_sequence([frames[0], frames[1], frames[2][:32]], k)


@pytest.mark.parametrize("name, value", [("frames", 3.5), ("seed", 1.5), ("moving_objects", 0.5), ("sequences", 1.0)])
def test_render_world_refuses_non_integers_by_name(name, value, tmp_path):
    from integrations.world import render_world

    args = dict(sequences=1, frames=3, size=(64, 96), progress=False)
    with pytest.raises(ValueError, match=f"{name} must be an integer, got {value}"):
        render_world(tmp_path / "w", **{**args, name: value})
    assert not (tmp_path / "w").exists()


def test_a_trainer_fitted_from_python_makes_its_folder(tiny_world, tmp_path):
    """Trainer(opts).fit() without train() failed on a missing log.csv."""
    from integrations.sc_depth.trainer import Trainer

    out = tmp_path / "deeper" / "r"
    assert Trainer(TrainOptions(data=str(tiny_world), out=str(out), **TRAIN)).fit() == out
    assert (out / "log.csv").is_file() and (out / "last.pt").is_file()
