"""Reading ``params.yaml`` and deriving every random stream from ``base.seed``.

Every random choice in the pipeline goes through :func:`rng`, keyed by names (stage, object id,
purpose), so that one object's draws do not depend on how many objects came before it, on the
order of parallel work, or on which stage asks.
"""

from __future__ import annotations

import math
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


#: The numbers of ``params.yaml`` that the stages turn into an int or a float where they use them,
#: with no check of their own (the simulation's and the model's configs check theirs): the key, its
#: kind ("count": an integer, "number": anything ``float`` reads, finite) and the least it may be.
#: ``n_jobs`` may also be joblib's -1.
NUMBERS = {
    "base.seed": ("count", 0),
    "generate.objects_per_shape": ("count", 1),
    "generate.points": ("count", 1),
    "generate.density": ("number", 0.0),
    "generate.n_jobs": ("count", 1),
    "keypoints.count": ("count", 2),
    "keypoints.normal_weight": ("number", 0.0),
    "label.n_jobs": ("count", 1),
    "train.lr": ("number", 0.0),
    "train.weight_decay": ("number", 0.0),
    "train.match_radius": ("number", 0.0),
}
#: Of ``NUMBERS``, those that must be above their least value, not merely at it.
ABOVE_LEAST = ("generate.density", "train.lr")


def checked_count(key: str, value: Any, least: int, path: str | Path) -> int:
    """``value`` if it is an integer at or above ``least`` (an ``n_jobs`` may also be joblib's
    -1), else an InputError naming ``path`` and the dotted ``key``."""
    jobs = key.rpartition(".")[2] == "n_jobs"
    if isinstance(value, int) and not isinstance(value, bool) and (
            value >= least or (jobs and value == -1)):
        return value
    raise InputError(path, f"{key} must be an integer >= {least}"
                           f"{' (or -1: every core)' if jobs else ''}, got {value!r}")


def check_numbers(params: dict[str, Any], path: str | Path) -> None:
    """An InputError naming ``path`` and the key for the first of ``NUMBERS`` present in
    ``params`` that is not a number of its kind at or above (``ABOVE_LEAST``: above) its least
    value; keys that are absent are the stages' to default."""
    for key, (kind, least) in NUMBERS.items():
        group, _, name = key.partition(".")
        if not isinstance(params.get(group), dict) or name not in params[group]:
            continue
        value = params[group][name]
        if kind == "count":
            checked_count(key, value, least, path)
            continue
        try:
            number = float(value) if not isinstance(value, bool) else math.nan
        except (TypeError, ValueError):
            number = math.nan
        above = key in ABOVE_LEAST
        if not (math.isfinite(number) and (number > least if above else number >= least)):
            raise InputError(path, f"{key} must be a number {'>' if above else '>='} {least:g}, "
                                   f"got {value!r}")


def load_params(path: str | Path | None = None) -> dict[str, Any]:
    """The whole of ``params.yaml`` as a dict (``path`` defaults to the repository's), its
    ``NUMBERS`` checked."""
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
    check_numbers(params, path)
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
