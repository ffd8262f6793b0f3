"""The documentation's code blocks run: every `>>>` example of these pages must hold."""
from __future__ import annotations

import doctest
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.mark.parametrize("page", ["augundo.md", "metrics.md"])
def test_doc_examples_run(page: str) -> None:
    flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    result = doctest.testfile(str(DOCS / page), module_relative=False, optionflags=flags)
    assert result.attempted > 5, f"{page} lost its examples"
    assert result.failed == 0


def test_the_release_loop_snippet_runs_on_normalised_frames() -> None:
    """docs/training.md's lines for SC-SfMLearner-Release's train.py, on frames normalised as its data
    loader does and networks that take them so: it runs (it fed the pipeline values down to -2 and
    let the loss normalise them again), and with every op at p = 0 it gives the release's own loss."""
    import torch

    import augundo
    from integrations.sc_depth.model import DispResNet, PoseResNet, total_loss

    text = (DOCS / "training.md").read_text()
    block = text[text.index("## Already have an SC-Depth training loop?"):]
    block = block[block.index("```python") + len("```python"):]
    code = block[:block.index("```")]
    torch.manual_seed(0)
    raw = [torch.rand(2, 3, 64, 96) for _ in range(3)]
    env = {
        "augundo": augundo, "torch": torch, "total_loss": total_loss,
        "disp_net": DispResNet(18, normalize_input=False).eval(),
        "pose_net": PoseResNet(18, normalize_input=False).eval(),
        "compute_pose_with_inv": lambda net, t, refs: ([net(t, r) for r in refs], [net(r, t) for r in refs]),
        "tgt_img": (raw[0] - 0.45) / 0.225, "ref_imgs": [(r - 0.45) / 0.225 for r in raw[1:]],
        "intrinsics": torch.tensor([[50.0, 0, 48], [0, 50.0, 32], [0, 0, 1]]).expand(2, 3, 3),
    }
    with torch.no_grad():
        exec(code, env)
        assert torch.isfinite(env["loss"])
        identity = augundo.preset("kitti-mono")
        for t in identity.transforms:
            t.p = 0.0
        env["pipe"] = identity
        exec(code.replace('pipe = augundo.preset("kitti-mono")\n', ""), env)
        plain, _ = total_loss(raw[0], raw[1:], 1.0 / env["disp_net"](env["tgt_img"])[0], env["ref_depths"],
                              env["poses"], env["poses_inv"], env["intrinsics"])
    torch.testing.assert_close(env["loss"], plain)
