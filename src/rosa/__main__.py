"""``python -m rosa ARGS`` = ``rosa ARGS``, for launchers that take a module (``torchrun -m``, ``accelerate launch -m``)."""

from __future__ import annotations

from rosa.cli import app

if __name__ == "__main__":
    app(prog_name="rosa")
