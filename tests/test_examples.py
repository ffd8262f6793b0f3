"""The examples that teach an API must run."""
from __future__ import annotations

import math

from conftest import load_example


def test_plug_into_sc_depth_runs_and_masks_the_loss(capsys):
    assert load_example("plug_into_sc_depth").main() == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith(f"step {i + 1}:") for i, line in enumerate(lines))
    values = dict(zip(lines[0].split()[2::2], map(float, lines[0].split()[3::2])))
    assert math.isfinite(values["loss"]) and 0 < values["photo_frac"] < 1
