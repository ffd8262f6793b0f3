"""Packaging: the library needs only torch and numpy; everything else is an extra."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXTRAS_ONLY = ("cv2", "skimage", "tqdm", "matplotlib", "kornia", "integrations")


def test_the_library_declares_only_torch_and_numpy():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    names = sorted(d.split(">")[0].split("=")[0].split("<")[0].strip() for d in project["dependencies"])
    assert names == ["numpy", "torch"]
    assert "torch>=2.4" in project["dependencies"]  # torch.is_autocast_enabled(device_type), torch.uint16
    assert (ROOT / "augundo" / "py.typed").is_file()


def test_import_augundo_works_without_the_extras():
    """Block every extra (an import of one raises ImportError) and run the package's own example."""
    code = (
        "import sys\n"
        f"for name in {EXTRAS_ONLY!r}: sys.modules[name] = None\n"
        "import torch, augundo\n"
        "out, record = augundo.preset('kitti-mono')({'image': torch.rand(2, 3, 64, 224)}, generator=0)\n"
        "pred, valid = record.undo(torch.rand(2, 1, 64, 224))\n"
        "print(pred.shape[0], valid.dtype)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["2", "torch.bool"]
