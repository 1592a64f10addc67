"""``python -m rosa.train ARGS`` = ``rosa train ARGS``, for launchers that take a module (torchrun -m, accelerate -m)."""

from __future__ import annotations

import sys

from rosa.cli import app

if __name__ == "__main__":
    app(["train", *sys.argv[1:]], prog_name="rosa")
