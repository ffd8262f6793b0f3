"""``python -m integrations.world --out DIR [...]``: render the synthetic world."""
import sys

from .dataset import main

if __name__ == "__main__":
    sys.exit(main())
