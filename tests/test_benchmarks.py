"""Every benchmark script runs, at a tiny size, and prints what its docs say it prints.

The figures themselves are measured by hand on a quiet machine (BENCHMARKS.md); these tests only
keep the scripts from rotting when the code they time changes (a renamed method once broke
``loss_masks.py`` unnoticed).
"""
from __future__ import annotations

from pathlib import Path

import pytest
import torch
from conftest import load_example

from integrations.sc_depth.options import TrainOptions
from integrations.sc_depth.trainer import train


def _run(name: str, argv: list[str], capsys) -> str:
    threads = torch.get_num_threads()
    try:
        assert load_example(name, "benchmarks").main(argv) == 0
    finally:
        torch.set_num_threads(threads)  # the scripts set their own thread count
    return capsys.readouterr().out


@pytest.fixture(scope="module")
def one_step_run(tiny_world: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bench") / "run"
    train(TrainOptions(data=str(tiny_world), out=str(out), aug="augundo", size=(64, 96), batch_size=2, steps=1,
                       val_every=0, progress=False, min_valid=100))
    return out


def test_augment_benchmark_prints_the_three_tables(capsys):
    out = _run("augment", ["--repeats", "1", "--batch", "2", "--size", "32x64", "--threads", "1",
                           "--allocator", "default"], capsys)  # in-process, "keep" is conftest's stand-in
    assert "kornia/augundo" in out and "neighbour" in out and "separate / default" in out
    assert "\ncpu    default" in out and "page faults per call" in out


def test_augment_benchmark_rows_with_and_without_freed_memory_kept():
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "augment.py"
    out = subprocess.run([sys.executable, str(script), "--repeats", "1", "--batch", "2", "--size", "32x64",
                          "--threads", "1"], capture_output=True, text=True, check=True).stdout
    assert "\ncpu    default" in out and ("\ncpu    keep" in out or "not glibc" in out)


def test_train_step_benchmark_modes(capsys):
    out = _run("train_step", ["--size", "64x64", "--batch-size", "2", "--repeats", "1", "--threads", "1"], capsys)
    assert all(f"\n{m} " in out for m in ("none", "standard", "naive", "augundo")) and "of the augundo step" in out
    assert "freed memory kept" in out  # the trainer's default malloc (conftest's stand-in here)


@pytest.mark.parametrize("extra", [["--augment-refs", "yes"], ["--malloc", "default"]])
def test_train_step_variants_refuse_options_they_would_ignore(extra, capsys):
    with pytest.raises(SystemExit):
        load_example("train_step", "benchmarks").main(["--variants", *extra])
    assert "--variants" in capsys.readouterr().err


@pytest.mark.slow
def test_train_step_benchmark_variants(capsys):
    out = _run("train_step", ["--variants", "--size", "64x64", "--batch-size", "2", "--repeats", "1",
                              "--threads", "1"], capsys)
    assert "baseline" in out and "val inference_mode" in out


def test_prune_speed_benchmark(capsys):
    out = _run("prune_speed", ["--size", "64x64", "--repeats", "1", "--onednn"], capsys)
    assert "filter shrunk" in out and "torch.mm ceiling" in out and "estimate:" in out and "dense / filter shrunk ~" in out
    assert "release's decoder operations" in out and "oneDNN forced" in out


def test_prune_speed_onednn_copy_computes_the_same_depth():
    bench = load_example("prune_speed", "benchmarks")
    net = bench.variants(0.556)["filter shrunk"]
    x = torch.rand(1, 3, 64, 64)
    with torch.inference_mode():
        torch.testing.assert_close(bench.with_onednn(net)(x)[0], net(x)[0], rtol=0, atol=1e-5)


def test_loss_masks_benchmark(tiny_world, capsys):
    out = _run("loss_masks", ["--data", str(tiny_world), "--size", "64x64", "--batch-size", "2", "--batches", "1"],
               capsys)
    assert out.splitlines()[-2].startswith("mean")


def test_pose_order_benchmark(one_step_run, tiny_world, capsys):
    out = _run("pose_order", ["--run", str(one_step_run), "--data", str(tiny_world)], capsys)
    values = {line[:28].strip(): line[28:].strip() for line in out.splitlines()}
    assert {"t(t, t+1)", "t(t+1, t)", "gt(t, t+1)", "cos(t, t+1)", "cos(t+1, t)"} <= set(values)
    assert all(-1.0 <= float(values[k]) <= 1.0 for k in ("cos(t, t+1)", "cos(t+1, t)"))


def test_conv_efficiency_benchmark(capsys):
    out = _run("conv_efficiency", ["--size", "64x64", "--batch-size", "1", "--repeats", "1", "--threads", "1",
                                   "--step-seconds", "10", "--ceiling-size", "256"], capsys)
    assert "ceiling: torch.mm" in out and "of the ceiling" in out and "with the convolutions at the torch.mm rate" in out
    # every convolution of the step is listed: 3 depth-net calls and 4 pose-net calls of ResNet-18 nets
    rows = [line for line in out.splitlines() if "->" in line and "x" in line.split()[1]]
    assert sum(line.split()[-3] == "3" for line in rows) == 34 and sum(line.split()[-3] == "4" for line in rows) == 24


def test_conv_efficiency_counts_multiply_accumulates_exactly():
    bench = load_example("conv_efficiency", "benchmarks")
    layers = bench.step_convolutions((64, 64), 2)
    first = layers[0]  # the depth encoder's 7x7 stride-2 conv: no input gradient in a step
    assert first["conv"].kernel_size == (7, 7) and not first["grad_input"]
    assert bench.conv_macs(first["conv"], first["out"]) == 2 * 32 * 32 * 64 * 3 * 49
    block = next(x for x in layers if x["shape"] == (2, 64, 16, 16) and x["conv"].kernel_size == (3, 3))
    assert block["grad_input"] and bench.conv_macs(block["conv"], block["out"]) == 2 * 16 * 16 * 64 * 64 * 9
    # the loss reads the finest disparity alone: the three coarse heads (1 output channel, not the finest) get
    # no backward, every other layer does
    heads = [x for x in layers if x["conv"].out_channels == 1]
    assert [x["backward"] for x in heads] == [False, False, False, True]
    assert all(x["backward"] for x in layers if x["conv"].out_channels != 1)


def test_forward_macs_counts_what_runs():
    bench = load_example("conv_efficiency", "benchmarks")
    conv = torch.nn.Conv2d(3, 8, 3, padding=1)
    assert bench.forward_macs(conv, torch.rand(2, 3, 10, 12)) == 2 * 10 * 12 * 8 * 3 * 9
    # the depth net without autograd: the encoder's convolutions as they are, the decoder's upsampled
    # convolutions as four 2x2 phases on the (h+1) x (w+1) replicate-padded map (maps of phase_min_pixels or more)
    # (a first call builds the phase kernels; forward_macs does not count it)
    from integrations.sc_depth.model.networks import DispResNet

    net = DispResNet(18).eval()
    H, W = 64, 96
    enc = bench.forward_macs(net.encoder, torch.rand(1, 3, H, W))
    enc_ch, dec_ch = (64, 64, 128, 256, 512), (16, 32, 64, 128, 256)
    dec, cin = 0, 512
    for i in range(4, -1, -1):
        h, w = H // 2 ** (i + 1), W // 2 ** (i + 1)  # the level's input size; it outputs 2h x 2w
        dec += 9 * cin * dec_ch[i] * h * w  # upconv (i, 0)
        if h * w >= net.decoder.phase_min_pixels:  # the upsampled channels, by phases
            dec += 4 * dec_ch[i] * dec_ch[i] * 4 * (h + 1) * (w + 1)
        else:  # a coarse map: the release's 3x3 on the upsampled map
            dec += 9 * dec_ch[i] * dec_ch[i] * 4 * h * w
        if i > 0:
            dec += 9 * enc_ch[i - 1] * dec_ch[i] * 4 * h * w  # the skip channels, 3x3
        cin = dec_ch[i]
    dec += 9 * 16 * H * W  # the finest head
    assert bench.forward_macs(net, torch.rand(1, 3, H, W)) == enc + dec


@pytest.mark.slow
def test_gpu_rows_script_runs_on_the_cpu_at_tiny_scale(tmp_path):
    """benchmarks/gpu_rows.sh is for a GPU machine, which this project has not had yet: its smoke mode
    runs the same three scripts on the CPU at their smallest inputs (about a minute on 2 cores)."""
    import os
    import subprocess

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "ALLOW_CPU": "1", "DEVICE": "cpu", "SMALL": "1"}
    env.pop("PY", None)
    proc = subprocess.run(["bash", str(root / "benchmarks" / "gpu_rows.sh"), str(tmp_path)], cwd=root, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    for name in ("augment", "prune_speed", "train_step"):
        text = (tmp_path / f"{name}.txt").read_text()
        assert text.rstrip().endswith("exit status 0"), text[-2000:]
    row = next(line for line in (tmp_path / "augment.txt").read_text().splitlines() if line.startswith("cpu    keep"))
    kornia_ms = float(row.split()[4])  # kornia is a dev extra, so its column has a number here
    assert kornia_ms > 0
    if not torch.cuda.is_available():  # without a GPU (and without ALLOW_CPU) the script refuses to run
        no_gpu = subprocess.run(["bash", str(root / "benchmarks" / "gpu_rows.sh"), str(tmp_path / "x")], cwd=root,
                                env={k: v for k, v in os.environ.items() if k not in ("ALLOW_CPU", "PY")},
                                capture_output=True, text=True, timeout=300)
        assert no_gpu.returncode != 0 and "no CUDA device" in no_gpu.stderr


def test_augment_benchmark_stages(capsys):
    out = _run("augment", ["--stages", "--repeats", "1", "--batch", "2", "--size", "32x64", "--threads", "1"], capsys)
    assert "colour (BRI CON SAT HUE) at p = 0" in out and "nothing applied" in out and "kornia / this" in out


def test_augment_floor_is_augundos_own_resampling_and_stages_keep_the_draws():
    """The floor resamples what augundo resamples (same matrices, same samples, views instead of
    gathers); a stage "X at p = 0" sets X's transforms to p = 0, so the other transforms draw the
    same values as in the whole preset (removing them shifted every later draw)."""
    import augundo

    bench = load_example("augment", "benchmarks")
    batch = bench.make_inputs(4, 32, 64, "cpu")
    pred = torch.rand(4, 1, 32, 64, generator=torch.Generator().manual_seed(1))
    floor = bench.bench_floor(batch, pred, 3)
    not_geometry = [c for k, codes in bench.STAGES.items() if not k.startswith("geometry") for c in codes]
    pipe = bench.at_p0(augundo.preset("kitti-completion"), not_geometry)  # geometry only, to compare images
    no_colour = bench.at_p0(augundo.preset("kitti-completion"), bench.STAGES["colour (BRI CON SAT HUE)"])
    gens = [torch.Generator().manual_seed(0) for _ in range(3)]
    whole = augundo.preset("kitti-completion")
    checked = 0
    for _ in range(3):
        out, record = pipe(batch, generator=gens[0])
        full = whole(batch, generator=gens[1])[1]
        assert torch.equal(record.matrix, full.matrix)
        assert torch.equal(no_colour(batch, generator=gens[2])[1].matrix, full.matrix)
        undone = record.undo(pred)[0]
        idx = bench.needs_interpolation(record.matrix, (32, 64))
        pieces = floor()
        image = torch.cat([p[0] for p in pieces]) if pieces else torch.empty(0, 3, 32, 64)
        back = torch.cat([p[1] for p in pieces]) if pieces else torch.empty(0, 1, 32, 64)
        torch.testing.assert_close(image, out["image"][idx], atol=1e-5, rtol=0)
        torch.testing.assert_close(back, undone[idx], atol=1e-5, rtol=0)
        checked += len(idx)
    assert checked > 0


def test_step_before_after_takes_the_start_up_out(tmp_path, capsys, monkeypatch):
    """s/step = (T(long) - T(short)) / (long - short): trees with 5 s and 1 s of start-up and 1.5 and
    1.0 s a step give 1.50x; the trees alternate, the first one first in even rounds."""
    bench = load_example("step_before_after", "benchmarks")
    calls = []

    def fake(tree, data, size, steps, threads):
        calls.append((tree.name, steps))
        return (5 + 1.5 * steps) if tree.name == "old" else (1 + 1.0 * steps)

    monkeypatch.setattr(bench, "seconds", fake)
    assert bench.main(["--before", str(tmp_path / "old"), "--after", str(tmp_path / "new"), "--rounds", "2"]) == 0
    out = capsys.readouterr().out
    assert "before: median 1.500 s/step" in out and "after: median 1.000 s/step" in out and "= 1.50x" in out
    assert calls == [("old", 2), ("old", 14), ("new", 2), ("new", 14), ("new", 2), ("new", 14), ("old", 2), ("old", 14)]
    with pytest.raises(SystemExit):
        bench.main(["--before", "x", "--short", "3", "--long", "3"])
