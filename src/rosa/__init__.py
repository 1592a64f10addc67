"""rosa: ROSA (robot state estimation data for VLA alignment) as a toolkit.

Data flow: sim -> data -> tokenizer -> model -> train -> policy -> evaluate -> experiments -> serve.
Importing ``rosa`` is cheap: it registers the Gymnasium envs and, when transformers is importable,
the coordinate-keeping vision tower with transformers' Auto classes, both lazily.
"""

from __future__ import annotations

__version__ = "0.1.0"

from rosa.core import (  # noqa: E402
    DIM_NAMES,
    STATE_INSTRUCTION,
    Bounds,
    Policy,
    Sample,
)

__all__ = ["DIM_NAMES", "STATE_INSTRUCTION", "Bounds", "Policy", "Sample", "__version__"]


def _register() -> None:
    import importlib

    # Each stage registers itself if it exists; a missing optional dependency must not break `import rosa`.
    for mod in ("rosa.sim.envs", "rosa.model.tower"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            # Only a missing *optional third-party* dependency is tolerated; our own bugs surface.
            if e.name is None or e.name.startswith("rosa"):
                raise


_register()
