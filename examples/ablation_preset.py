"""Ablation by the paper's codes: a preset with some augmentations disabled (supplement Table 2).

    python examples/ablation_preset.py      # writes examples/out/ablation.png (--out DIR: elsewhere)
"""
from __future__ import annotations

import torch
from _common import motorcycle, out_folder, rgb, save_grid

import augundo


def main(argv: list[str] | None = None) -> None:
    out_dir = out_folder(__doc__, argv)
    one = motorcycle()
    batch = {k: v.repeat(3, *[1] * (v.ndim - 1)) for k, v in one.items()}
    rows = []
    for disable in ([], ["ROT", "RZU"], ["BRI", "CON", "SAT", "HUE"], ["FLP", "TRN", "ROT", "RZD", "RZU"]):
        pipe = augundo.preset("void-completion", disable=disable)
        out, record = pipe(batch, generator=torch.Generator().manual_seed(7))
        label = "all" if not disable else "no " + "+".join(disable)
        print(f"{label:<28} codes={pipe.codes}")
        rows.append([(f"{label}: sample {b}", rgb(out["image"][b])) for b in range(3)])
    print("wrote", save_grid(out_dir / "ablation.png", rows, "void-completion preset, codes disabled"))


if __name__ == "__main__":
    main()
