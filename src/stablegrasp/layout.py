"""Where the pipeline's stages read and write (``docs/data.md``), and the readers of the files
that more than one stage reads (the objects' index, an object's ``meta.json``, its keypoints,
its labels, the training split), each checked where its readers use it, so that a broken file
is one line naming it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from stablegrasp.errors import InputError
from stablegrasp.shapes import KINDS
from stablegrasp.storage import load_json, load_npy, load_npz


@dataclass(frozen=True)
class StagePaths:
    """The data a stage reads and the metrics file and figure folder it writes."""

    objects: Path
    keypoints: Path
    labels: Path
    models: Path
    metrics: Path
    figures: Path

    @classmethod
    def under(cls, root: Path, stage: str) -> "StagePaths":
        """The layout of a checkout at ``root`` for ``stage`` (``reports/metrics/<stage>.json``,
        ``reports/figures/<stage>/``)."""
        root = Path(root)
        return cls(objects=root / "data/objects", keypoints=root / "data/keypoints",
                   labels=root / "data/labels", models=root / "models",
                   metrics=root / "reports/metrics" / f"{stage}.json",
                   figures=root / "reports/figures" / stage)


def read_index(path: Path) -> list[dict[str, str]]:
    """The objects of ``data/objects/index.json``, in its order: each a dict with an ``id``, a
    plain name (a folder under ``data/``, used once), and a ``kind`` among the shapes; anything
    else is an InputError naming it."""
    index = load_json(path)
    objects = index.get("objects") if isinstance(index, dict) else None
    if not isinstance(objects, list) or not all(
            isinstance(o, dict) and isinstance(o.get("id"), str) and isinstance(o.get("kind"), str)
            for o in objects):
        raise InputError(path, 'expected {"objects": [{"id": ..., "kind": ...}, ...]}')
    bad = next((o["id"] for o in objects if o["id"] in ("", ".", "..")
                or Path(o["id"]).name != o["id"] or "\\" in o["id"]), None)
    if bad is not None:
        raise InputError(path, f"object id {bad!r} is not a plain folder name")
    unknown = next((o["kind"] for o in objects if o["kind"] not in KINDS), None)
    if unknown is not None:
        raise InputError(path, f"unknown kind {unknown!r} (the shapes: {', '.join(KINDS)})")
    ids = [o["id"] for o in objects]
    if len(set(ids)) < len(ids):
        twice = next(i for i in ids if ids.count(i) > 1)
        raise InputError(path, f"object id {twice!r} is listed more than once")
    return objects


def read_keypoints(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(raw (6, n) array, points (n, 3) float64, outward normals (n, 3) float64) of one file."""
    raw = load_npy(path)
    if raw.ndim != 2 or raw.shape[0] != 6 or raw.shape[1] < 2 or not np.all(np.isfinite(raw)):
        raise InputError(path, f"expected a finite (6, n) keypoint array, got {raw.shape}")
    kp = raw.astype(np.float64)
    return raw, kp[:3].T.copy(), kp[3:].T.copy()


def read_labels(path: Path, n: int) -> dict[str, np.ndarray]:
    """The arrays of one labels file for ``n`` keypoints, checked where its readers use them:
    S (n, n) and best_pair (2,) indices below n; anything else is an InputError naming it."""
    labels = load_npz(path)
    missing = [k for k in ("S", "best_pair") if k not in labels]
    if missing:
        raise InputError(path, f"lacks {' and '.join(missing)} (not a labels file?)")
    S, best = labels["S"], labels["best_pair"]
    if S.shape != (n, n):
        raise InputError(path, f"S must be ({n}, {n}) for its {n} keypoints, got {S.shape}")
    if best.shape != (2,) or not np.issubdtype(best.dtype, np.integer) or not np.all(
            (best >= 0) & (best < n)):
        raise InputError(path, f"best_pair must be two keypoint indices below {n}, got {best}")
    return labels


def read_meta(path: Path) -> tuple[np.ndarray, float, str]:
    """(centre of mass (3,), mass, kind) from an object's meta.json."""
    return check_meta(path, load_json(path))


def check_meta(path: Path, meta: object) -> tuple[np.ndarray, float, str]:
    """(centre of mass (3,), mass, kind) of the record ``meta`` read from ``path``; one without
    them, or with a non-finite or negative one, is an InputError naming ``path``."""
    try:
        com = np.asarray(meta["center_of_mass"], dtype=np.float64).reshape(3)
        mass = float(meta["mass"])
        kind = str(meta["kind"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"needs center_of_mass (3 numbers), mass and kind: {exc}") from None
    if not (np.all(np.isfinite(com)) and np.isfinite(mass) and mass >= 0):
        raise InputError(path, "center_of_mass and mass must be finite, mass non-negative")
    return com, mass, kind


def read_split(path: Path, known: Iterable[str] | None = None) -> dict[str, list[str]]:
    """The object ids of ``models/split.json`` by part (train, val, test), its test list not
    empty and, when ``known`` ids are given, all among them; anything else is an InputError
    naming it."""
    split = load_json(path)
    if not (isinstance(split, dict) and all(
            isinstance(ids, list) and all(isinstance(i, str) for i in ids) for ids in split.values())):
        raise InputError(path, "expected lists of object ids by part (train, val, test)")
    if not split.get("test"):
        raise InputError(path, "no 'test' list of object ids")
    unknown = [] if known is None else sorted(set(split["test"]) - set(known))
    if unknown:
        raise InputError(path, f"test ids not among the objects: {', '.join(unknown[:3])}"
                               f"{f' and {len(unknown) - 3} more' if len(unknown) > 3 else ''}")
    return split
