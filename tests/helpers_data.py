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


def on_a_table(radius: float, count: int = 3000, seed: int = 0, noise: float = 3e-4
               ) -> tuple[np.ndarray, int]:
    """Points ``(count, 3)`` of a 5 x 4 x 7 cm box standing on z = 0 (its bottom unseen) and of
    the table around it out to ``radius`` (m), the table's first, with ``noise`` (m) of Gaussian
    noise; and how many are the table's."""
    gen = np.random.default_rng(seed)
    half = np.array([0.025, 0.02, 0.035])
    areas = np.array([half[1] * half[2], half[1] * half[2], half[0] * half[2], half[0] * half[2],
                      half[0] * half[1]]) * 4.0  # four sides and the top
    table_area = np.pi * radius ** 2 - 4.0 * half[0] * half[1]
    share = table_area / (table_area + areas.sum())
    on_table = int(round(count * share))
    face = gen.choice(5, size=count - on_table, p=areas / areas.sum())
    box = gen.uniform(-half, half, (len(face), 3))
    axis, sign = np.array([0, 0, 1, 1, 2])[face], np.array([1, -1, 1, -1, 1])[face]
    box[np.arange(len(face)), axis] = sign * half[axis]
    table = []
    while len(table) < on_table:
        xy = gen.uniform(-radius, radius, (on_table, 2))
        keep = (np.hypot(*xy.T) <= radius) & ~np.all(np.abs(xy) <= half[:2], axis=1)
        table.extend(xy[keep])
    table = np.column_stack([np.array(table[:on_table]), np.zeros(on_table)])
    return np.vstack([table, box + [0.0, 0.0, half[2]]]) + gen.normal(0, noise, (count, 3)), on_table
