"""Reading ``params.yaml`` and deriving every random stream from ``base.seed``.

Every random choice in the pipeline goes through :func:`rng`, keyed by names (stage, object id,
purpose), so that one object's draws do not depend on how many objects came before it, on the
order of parallel work, or on which stage asks.
"""

from __future__ import annotations

import zlib
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from stablegrasp.errors import InputError



def find_root() -> Path:
    """The checkout this process works in: the nearest folder at or above the working directory
    that holds both ``dvc.yaml`` and ``params.yaml``, else the one the package lives in.

    DVC runs an experiment's stages in a temporary copy of the workspace (``dvc exp run
    --temp``, the queue), so the stages must read and write that copy, not the package's.
    """
    here = Path.cwd()
    for folder in (here, *here.parents):
        if (folder / "dvc.yaml").is_file() and (folder / "params.yaml").is_file():
            return folder
    return Path(__file__).resolve().parents[2]


REPO_ROOT = find_root()
PARAMS_FILE = REPO_ROOT / "params.yaml"


def load_params(path: str | Path | None = None) -> dict[str, Any]:
    """The whole of ``params.yaml`` as a dict (``path`` defaults to the repository's)."""
    path = Path(path) if path is not None else PARAMS_FILE
    try:
        with open(path, encoding="utf-8") as fh:
            params = yaml.safe_load(fh)
    except OSError as exc:
        raise InputError(path, f"cannot read parameters: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise InputError(path, f"not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(params, dict) or "base" not in params:
        raise InputError(path, "expected a mapping with a 'base' group")
    return params


def _key_to_int(key: str | int) -> int:
    if isinstance(key, (int, np.integer)):
        return int(key)
    return zlib.crc32(str(key).encode("utf-8"))


def seed_sequence(seed: int, *keys: str | int) -> np.random.SeedSequence:
    """A SeedSequence for ``base.seed`` and a path of names, stable across runs and machines."""
    return np.random.SeedSequence([int(seed), *(_key_to_int(k) for k in keys)])


def rng(seed: int, *keys: str | int) -> np.random.Generator:
    """A NumPy generator for ``base.seed`` and a path of names, e.g. ``rng(seed, "generate", oid)``."""
    return np.random.default_rng(seed_sequence(seed, *keys))


def int_seed(seed: int, *keys: str | int) -> int:
    """A 31-bit integer seed (for torch, Lightning, pybullet) derived like :func:`rng`."""
    return int(seed_sequence(seed, *keys).generate_state(1, dtype=np.uint32)[0] & 0x7FFFFFFF)
