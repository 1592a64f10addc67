"""rosa: ROSA (robot state estimation data for VLA alignment) as a toolkit.

Data flow: sim -> data -> tokenizer -> model -> train -> policy -> evaluate -> experiments -> serve.
Importing ``rosa`` is cheap (no torch, no transformers): it registers the Gymnasium envs, and the
coordinate-keeping vision tower joins transformers' Auto classes as soon as transformers is imported.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from importlib.machinery import ModuleSpec
from types import ModuleType

__version__ = "0.1.0"

from rosa.core import (  # noqa: E402
    DIM_NAMES,
    STATE_INSTRUCTION,
    Bounds,
    Policy,
    Sample,
)

__all__ = ["DIM_NAMES", "STATE_INSTRUCTION", "Bounds", "Policy", "Sample", "__version__"]


def _import_optional(mod: str) -> None:
    try:
        importlib.import_module(mod)
    except ModuleNotFoundError as e:
        # Only a missing *optional third-party* dependency is tolerated; our own bugs surface.
        if e.name is None or e.name.startswith("rosa"):
            raise


class _AfterImport:
    """A one-shot import hook: runs ``callback`` right after the module ``name`` has been executed.

    Why: registering our tower with transformers' Auto classes needs torch and transformers, which take seconds
    to import, and ``rosa --help`` or a data-only script needs neither. With the hook, ``import rosa`` stays cheap
    and ``LlavaForConditionalGeneration.from_pretrained(ckpt)`` still finds the tower, whenever transformers comes.
    """

    def __init__(self, name: str, callback: Callable[[], None]) -> None:
        self.name, self.callback = name, callback

    def find_spec(self, fullname: str, path: object = None, target: object = None) -> ModuleSpec | None:
        if fullname != self.name:
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(fullname)  # the spec every other finder would give
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        loader, callback = spec.loader, self.callback

        class _Then:
            def create_module(self, s: ModuleSpec) -> ModuleType | None:
                return loader.create_module(s)

            def exec_module(self, module: ModuleType) -> None:
                module.__loader__ = spec.loader = loader  # the module keeps its own loader
                loader.exec_module(module)
                callback()

        spec.loader = _Then()
        return spec


def _register() -> None:
    # Gymnasium ids are cheap to register (no MuJoCo until an env is built).
    _import_optional("rosa.sim.envs")
    if "transformers" in sys.modules:
        _import_optional("rosa.model.tower")
    elif not any(isinstance(f, _AfterImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterImport("transformers", lambda: _import_optional("rosa.model.tower")))


_register()
