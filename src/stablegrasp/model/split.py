"""The one train / validation / test split of the objects: by object, stratified by shape, seeded."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from stablegrasp.errors import InputError
from stablegrasp.params import PARAMS_NAME, rng

SPLITS = ("train", "val", "test")


def split_objects(index: Mapping | Sequence[Mapping], fractions: Mapping[str, float],
                  seed: int) -> dict[str, list[str]]:
    """Split object ids into ``{"train": [...], "val": [...], "test": [...]}``.

    index : ``data/objects/index.json`` (``{"objects": [{"id", "kind"}, ...]}``) or its list.
    fractions : ``{"train": f, "val": f, "test": f}`` summing to 1. Within each kind the ids are
    shuffled by ``rng(seed, "split", kind)`` and cut by the rounded cumulative fractions, so a
    kind's split does not depend on the other kinds. Each list keeps the index's order.
    """
    objects = index["objects"] if isinstance(index, Mapping) else index
    if not (isinstance(fractions, Mapping) and set(fractions) == set(SPLITS)
            and np.isclose(sum(float(fractions[s]) for s in SPLITS), 1.0)):
        raise InputError(PARAMS_NAME, f"train.split must be the fractions {', '.join(SPLITS)} "
                                      f"adding up to 1, got {fractions!r}")
    by_kind: dict[str, list[str]] = {}
    for obj in objects:
        by_kind.setdefault(obj["kind"], []).append(obj["id"])
    assignment: dict[str, str] = {}
    for kind, ids in by_kind.items():
        order = rng(seed, "split", kind).permutation(len(ids))
        cuts = np.round(np.cumsum([float(fractions[s]) for s in SPLITS]) * len(ids)).astype(int)
        start = 0
        for name, stop in zip(SPLITS, cuts):
            for i in order[start:stop]:
                assignment[ids[i]] = name
            start = stop
    return {name: [o["id"] for o in objects if assignment[o["id"]] == name] for name in SPLITS}
