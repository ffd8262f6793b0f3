"""Child process of ``world.render_world`` when it renders sequences in parallel.

``python -m integrations.world.worker SPEC`` with SPEC a JSON object
``{"jobs": [[name, entropy], ...], "tmp": folder, "frames": M, "size": [H, W], "moving_objects": K}``
renders each job into ``tmp/name`` and prints one line per finished frame (the parent's progress
bar); a failure prints its traceback on stderr and exits with status 1.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2


class _LinePerFrame:
    def update(self, n: int) -> None:
        sys.stdout.write("frame\n" * n)
        sys.stdout.flush()


def main(argv: list[str]) -> int:
    """Render the jobs of the JSON spec ``argv[0]``; returns the exit status."""
    from .dataset import render_sequence

    spec = json.loads(argv[0])
    cv2.setNumThreads(1)  # one core per worker
    for name, entropy in spec["jobs"]:
        render_sequence(Path(spec["tmp"]) / name, list(entropy), int(spec["frames"]), tuple(spec["size"]),
                        int(spec["moving_objects"]), _LinePerFrame())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
