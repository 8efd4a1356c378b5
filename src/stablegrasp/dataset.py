"""The generate stage: objects, their meshes and physics, and their two dense clouds.

For every object id (``<kind>_<index:03d>``, ``generate.objects_per_shape`` per kind) one random
stream ``rng(seed, "generate", id)`` draws, in this order, the sizes, the yaw, the sampled cloud,
the cameras' azimuth offset and the depth noise; the stitched cloud's resampling has its own
stream ``rng(seed, "generate", id, "stitch")`` so that :func:`restitch` can rerun it from the saved
depth images. So an object does not depend on any other, nor on how many workers make them:
the same seed gives the same bytes. The files and their formats are those of ``docs/data.md``
(``data/objects/``).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import trimesh
from joblib import Parallel, delayed
from tqdm import tqdm

from stablegrasp import sensing, shapes
from stablegrasp.params import rng
from stablegrasp.storage import (atomic_dir, atomic_path, load_json, load_npz, save_json, save_npy,
                                 save_npz)

log = logging.getLogger(__name__)

#: Decimal digits of the vertices in ``mesh.obj`` (0.01 micrometre).
OBJ_DIGITS = 8


def object_ids(objects_per_shape: int) -> list[tuple[str, str]]:
    """``(id, kind)`` of every object in the dataset's fixed order (kind, then index)."""
    return [(f"{kind}_{index:03d}", kind) for kind in shapes.KINDS
            for index in range(objects_per_shape)]


def sample_surface(mesh: trimesh.Trimesh, count: int, rng_: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points uniform on the surface of ``mesh`` and their face normals, ``(count, 3)``
    each."""
    points, faces = trimesh.sample.sample_surface(mesh, count, seed=rng_)
    return np.asarray(points, dtype=np.float64), np.asarray(mesh.face_normals[faces])


def _cameras(mesh: trimesh.Trimesh, cam: Mapping[str, Any], rng_: np.random.Generator
             ) -> list[sensing.Camera]:
    offset = rng_.uniform(0.0, 2.0 * np.pi / cam["count"])
    return sensing.ring_cameras(mesh.bounds.mean(axis=0), cam["count"], cam["width"],
                                cam["height"], cam["fov_deg"], cam["distance"],
                                cam["elevation_deg"], offset)


def _save_cloud(directory: Path, source: str, points: np.ndarray, normals: np.ndarray) -> None:
    save_npy(directory / f"{source}.npy", points.T.astype(np.float32))
    save_npy(directory / f"{source}_normals.npy", normals.T.astype(np.float32))


def _save_mesh(path: Path, mesh: trimesh.Trimesh) -> None:
    text = trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_color=False,
                                           include_texture=False, digits=OBJ_DIGITS)
    with atomic_path(path, ".obj") as tmp:
        tmp.write_text(text, encoding="utf-8")


def stitch_depths(depths: np.ndarray, cameras: list[sensing.Camera], gen: Mapping[str, Any],
                  seed: int, object_id: str) -> sensing.Stitched:
    """The stitched cloud of ``object_id`` from its depth images ``(k, h, w)`` and cameras, as
    the stage makes it (its resampling has its own stream, so this reruns it exactly)."""
    return sensing.stitch(depths, cameras, gen["table_clearance"], gen["voxel_size"],
                          gen["normal_neighbours"], gen["points"],
                          rng(seed, "generate", object_id, "stitch"))


def restitch(directory: str | Path, gen: Mapping[str, Any], seed: int) -> sensing.Stitched:
    """Rerun the stitching of the object saved in ``directory`` from its ``depth.npz`` and the
    cameras of its ``meta.json``."""
    directory = Path(directory)
    meta = load_json(directory / "meta.json")
    cameras = [sensing.Camera.from_json(c) for c in meta["cameras"]]
    return stitch_depths(load_npz(directory / "depth.npz")["depth"], cameras, gen, seed,
                         meta["id"])


def generate_object(object_id: str, kind: str, gen: Mapping[str, Any], seed: int,
                    directory: Path) -> dict[str, Any]:
    """Make one object and write its files into ``directory``; returns its figures for the
    metrics (sizes, the stitched points' distances to the mesh ``(points,)``, voxel count)."""
    stream = rng(seed, "generate", object_id)
    sizes = shapes.draw_sizes(kind, gen["sizes"], stream)
    yaw = float(stream.uniform(0.0, 2.0 * np.pi))
    mesh = shapes.build_mesh(kind, sizes, yaw, gen["mesh"]["sphere_subdivisions"],
                             gen["mesh"]["sections"])
    physics = shapes.mass_properties(mesh, gen["density"])
    sampled, sampled_normals = sample_surface(mesh, gen["points"], stream)
    cameras = _cameras(mesh, gen["cameras"], stream)
    depths = sensing.render_views(mesh, cameras, gen["noise"]["base"], gen["noise"]["quadratic"],
                                  stream)
    stitched = stitch_depths(depths, cameras, gen, seed, object_id)
    if stitched.voxels < gen["points"]:
        log.warning("%s: only %d stitched voxels for %d points; some repeat", object_id,
                    stitched.voxels, gen["points"])

    directory.mkdir(parents=True, exist_ok=True)
    _save_mesh(directory / "mesh.obj", mesh)
    _save_cloud(directory, "sampled", sampled, sampled_normals)
    _save_cloud(directory, "stitched", stitched.points, stitched.normals)
    save_npz(directory / "depth.npz", depth=depths)
    save_json(directory / "meta.json", {
        "id": object_id, "kind": kind, "sizes": sizes, "yaw": yaw,
        "density": float(gen["density"]), **physics,
        "extent": mesh.extents.tolist(), "cameras": [c.to_json() for c in cameras],
    })
    return {"id": object_id, "kind": kind, "sizes": sizes, "voxels": stitched.voxels,
            "distance": sensing.surface_distance(mesh, stitched.points)}


def _metrics(rows: list[dict[str, Any]], gen: Mapping[str, Any], seconds: float) -> dict:
    by_kind: dict[str, Any] = {}
    for kind in shapes.KINDS:
        mine = [r for r in rows if r["kind"] == kind]
        if not mine:
            continue
        distance = np.concatenate([r["distance"] for r in mine])
        names = mine[0]["sizes"].keys()
        by_kind[kind] = {
            "objects": len(mine),
            "sizes": {n: [min(r["sizes"][n] for r in mine), max(r["sizes"][n] for r in mine)]
                      for n in names},
            "stitched_to_mesh_m": {"median": float(np.median(distance)),
                                   "p95": float(np.percentile(distance, 95))},
            "stitched_voxels_min": min(r["voxels"] for r in mine),
            "objects_with_repeated_points": sum(r["voxels"] < gen["points"] for r in mine),
        }
    return {"objects": len(rows), "points": int(gen["points"]), "sources": list(shapes.SOURCES),
            "by_kind": by_kind, "seconds": round(seconds, 2)}


def generate_dataset(out_dir: str | Path, gen: Mapping[str, Any], seed: int,
                     metrics_path: str | Path | None = None, n_jobs: int | None = None) -> dict:
    """Write the whole of ``data/objects/`` (``out_dir``, replaced atomically) from the
    ``generate`` params group ``gen`` and ``base.seed``; returns (and writes to
    ``metrics_path``) the stage's metrics. ``n_jobs`` defaults to ``gen["n_jobs"]``."""
    shapes.check_size_ranges(gen["sizes"])
    start = time.perf_counter()
    ids = object_ids(int(gen["objects_per_shape"]))
    n_jobs = int(gen.get("n_jobs", 1) if n_jobs is None else n_jobs)
    with atomic_dir(out_dir) as tmp:
        jobs = (delayed(generate_object)(oid, kind, gen, seed, tmp / oid) for oid, kind in ids)
        results = Parallel(n_jobs=n_jobs, return_as="generator")(jobs)
        rows = list(tqdm(results, total=len(ids), desc="generate", unit="object", disable=None))
        save_json(tmp / "index.json", {"objects": [{"id": oid, "kind": kind}
                                                   for oid, kind in ids]})
    metrics = _metrics(rows, gen, time.perf_counter() - start)
    if metrics_path is not None:
        save_json(metrics_path, metrics)
    return metrics
