"""Comparing two label stages' outputs: the labels files under a folder, array by array."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stablegrasp.shapes import SOURCES
from stablegrasp.storage import load_npz

#: Label arrays that depend only on the inputs, so two runs must agree on them bit for bit.
EXACT = ("S", "epsilon", "force_closure", "best_pair", "fingerprint")
LABEL_FILES = {f"{source}.npz" for source in SOURCES}


def labels_of(folder: Path) -> dict[str, dict[str, np.ndarray]]:
    """The labels files under ``folder`` (not a writer's hidden temporary files), loaded."""
    return {str(p.relative_to(folder)): load_npz(p) for p in sorted(folder.rglob("*.npz"))
            if p.name in LABEL_FILES}


def assert_same_labels(a: Path, b: Path) -> None:
    """The same labels files under ``a`` and ``b``, at least one, equal in every :data:`EXACT` array."""
    first, second = labels_of(a), labels_of(b)
    assert sorted(first) == sorted(second) and first
    for name in first:
        for key in EXACT:
            np.testing.assert_array_equal(first[name][key], second[name][key],
                                          err_msg=f"{b}: {name} {key}")
