"""``python -m rosa.train ARGS`` = ``rosa train ARGS``, for launchers that take a module (torchrun -m, accelerate -m).

It hands its arguments to the package's own entry point (:mod:`rosa.__main__`, above every stage) instead of
importing the CLI: the training stage never depends on the layer that drives it.
"""

from __future__ import annotations

import runpy
import sys

if __name__ == "__main__":
    sys.argv[1:1] = ["train"]
    runpy.run_module("rosa", run_name="__main__", alter_sys=True)
