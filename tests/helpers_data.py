"""Small synthetic data for the data tests: a tiny generate params group and a tiny dataset."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from stablegrasp.params import load_params

TINY_SEED = 12345


def tiny_generate_params(objects_per_shape: int = 1) -> dict:
    """The repository's ``generate`` group with ``objects_per_shape`` objects per kind."""
    gen = copy.deepcopy(load_params()["generate"])
    gen["objects_per_shape"] = objects_per_shape
    return gen


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """``(objects_dir, gen, metrics)`` of a one-object-per-kind dataset, generated once."""
    from stablegrasp.dataset import generate_dataset

    gen = tiny_generate_params()
    out = tmp_path_factory.mktemp("data") / "objects"
    metrics = generate_dataset(out, gen, TINY_SEED, n_jobs=1)
    return out, gen, metrics


def sphere_cloud(n: int = 400, radius: float = 0.03, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(points, normals)`` ``(n, 3)`` each: a sphere of ``radius`` centred at (0, 0, radius)."""
    rng = np.random.default_rng(seed)
    normals = rng.standard_normal((n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals * radius + [0.0, 0.0, radius], normals
