"""The one train / validation / test split of the objects: by object, stratified by shape, seeded."""

from __future__ import annotations

from typing import Mapping, Sequence

from stablegrasp.params import SPLITS, rng, split_sizes


def split_objects(index: Mapping | Sequence[Mapping], fractions: Mapping[str, float],
                  seed: int) -> dict[str, list[str]]:
    """Split object ids into ``{"train": [...], "val": [...], "test": [...]}``.

    index : ``data/objects/index.json`` (``{"objects": [{"id", "kind"}, ...]}``) or its list.
    fractions : ``{"train": f, "val": f, "test": f}`` summing to 1. Within each kind the ids are
    shuffled by ``rng(seed, "split", kind)`` and cut by the rounded cumulative fractions, so a
    kind's split does not depend on the other kinds. Each list keeps the index's order.
    """
    objects = index["objects"] if isinstance(index, Mapping) else index
    split_sizes(fractions, 0)  # the fractions' own check, before any object is read
    by_kind: dict[str, list[str]] = {}
    for obj in objects:
        by_kind.setdefault(obj["kind"], []).append(obj["id"])
    assignment: dict[str, str] = {}
    for kind, ids in by_kind.items():
        order = rng(seed, "split", kind).permutation(len(ids))
        start = 0
        for name, size in zip(SPLITS, split_sizes(fractions, len(ids))):
            for i in order[start:start + size]:
                assignment[ids[i]] = name
            start += size
    return {name: [o["id"] for o in objects if assignment[o["id"]] == name] for name in SPLITS}
