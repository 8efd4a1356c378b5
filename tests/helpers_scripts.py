"""The project's scripts (``benchmarks/``, ``ablations/``) loaded as modules for their tests."""

from __future__ import annotations

import importlib.util
import sys
from types import ModuleType

from stablegrasp.params import REPO_ROOT


def load_script(relative: str, name: str) -> ModuleType:
    """The script at ``relative`` (to the checkout) as the module ``name``, with its folder on
    ``sys.path`` as when it runs as a script (so that it can import its neighbours)."""
    path = REPO_ROOT / relative
    if str(path.parent) not in sys.path:
        sys.path.insert(0, str(path.parent))
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
