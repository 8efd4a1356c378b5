"""The ``label`` stage: S, epsilon and force closure of every keypoint pair of every object.

For each object of ``data/objects/index.json`` and each cloud source, the keypoints
``data/keypoints/<id>/<source>.npy`` (6, n), the centre of mass and the mass of
``data/objects/<id>/meta.json`` give ``data/labels/<id>/<source>.npz`` (docs/data.md). Work is
spread with joblib (``label.backend``: loky, or dask on the cluster at ``label.scheduler``, a
local one when empty). The stage resumes: a labels file whose fingerprint (the keypoint bytes,
mass, centre of mass, the label parameters, the model's source code and the CPU kernels,
``stablegrasp.kernels``) matches is kept, a stale one is recomputed, and files of objects no
longer listed are deleted. Every file is written atomically, so a killed run leaves none
half-written.

The labels depend only on their inputs, so two runs give the same bytes. The time each cloud
took (and its coarse-estimate errors) is a measurement, not a label: it goes to a separate
record (``reports/label_times.json`` in the pipeline), kept across resumed runs and flushed as
the work goes, from which the metrics' timing figures are taken.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import hashlib
import json
import logging
import shutil
import time
from pathlib import Path
from typing import Any, Iterator, Mapping

import joblib
import numpy as np
from tqdm import tqdm

from stablegrasp import kernels
from stablegrasp.errors import SERVICE_TIMEOUT, InputError, about
from stablegrasp.layout import read_index, read_keypoints, read_meta
from stablegrasp.mechanics import (StabilityConfig, direction_set, object_labels, object_radius,
                                   pair_stability)
from stablegrasp.mechanics import config as mconfig
from stablegrasp.params import PARAMS_NAME, RULES, check_value, finite_number
from stablegrasp.shapes import KINDS, SOURCES
from stablegrasp.storage import load_json, load_npz, save_json, save_npz

log = logging.getLogger(__name__)

#: Directions of the large set that the direction-set error is measured against.
REFERENCE_DIRECTIONS = 1 << 15
#: The code a labels file depends on besides its inputs and parameters: the model's sources.
MECHANICS_DIR = Path(mconfig.__file__).parent
_LABEL_KEYS = ("S", "epsilon", "force_closure", "best_pair", "fingerprint")
#: Computed clouds between two flushes of the time record.
TIMES_FLUSH_EVERY = 50


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """Hex digest of the sources of ``stablegrasp.mechanics`` (its constants included)."""
    h = hashlib.sha256()
    for path in sorted(MECHANICS_DIR.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def fingerprint(raw: np.ndarray, com: np.ndarray, mass: float, config: StabilityConfig) -> str:
    """Hex digest of everything a labels file is computed from: the keypoint array's bytes,
    mass, centre of mass, the label parameters, the model's code and the CPU kernels in force."""
    h = hashlib.sha256()
    h.update(f"{raw.dtype.str}{raw.shape}".encode())
    h.update(np.ascontiguousarray(raw).tobytes())
    h.update(json.dumps({"com": [float(x) for x in com], "mass": float(mass),
                         "config": config.as_dict(), "code": code_digest(),
                         "kernels": kernels.in_force()},
                        sort_keys=True).encode())
    return h.hexdigest()


def label_cloud(points: np.ndarray, normals: np.ndarray, com: np.ndarray, mass: float,
                config: StabilityConfig) -> tuple[dict[str, np.ndarray], np.ndarray, float]:
    """The arrays of one labels file (without fingerprint), the coarse errors (m, levels - 1)
    and the seconds it took.

    points, normals : (n, 3) float64 keypoints and outward normals; com : (3,); mass : kg.
    """
    start = time.perf_counter()
    labels = object_labels(points, normals, center=com, mass=mass, config=config)
    arrays = {"S": labels.S, "epsilon": labels.epsilon, "force_closure": labels.force_closure,
              "best_pair": labels.best_pair}
    return arrays, labels.coarse_error, time.perf_counter() - start


def _summary(object_id: str, kind: str, source: str, arrays: Mapping[str, np.ndarray],
             digest: str, coarse_error: np.ndarray | None, seconds: float | None
             ) -> dict[str, Any]:
    """One cloud's row for the metrics; ``seconds`` and ``coarse_error`` are None when the
    labels were current and not recomputed (the time record then supplies them)."""
    S = arrays["S"]
    n = len(S)
    iu = np.triu_indices(n, 1)
    return {"id": object_id, "kind": kind, "source": source, "skipped": seconds is None,
            "fingerprint": digest, "seconds": seconds, "holding": float(np.mean(S[iu] > 0)),
            "best_S": float(S.max()),
            "coarse_error": None if coarse_error is None
            else np.asarray(coarse_error, dtype=float).tolist()}


def label_one(object_id: str, source: str, objects_dir: str, keypoints_dir: str, out_dir: str,
              config: StabilityConfig) -> dict[str, Any]:
    """Label one cloud unless its file is current; returns its summary for the metrics."""
    raw, points, normals = read_keypoints(Path(keypoints_dir) / object_id / f"{source}.npy")
    com, mass, kind = read_meta(Path(objects_dir) / object_id / "meta.json")
    digest = fingerprint(raw, com, mass, config)
    path = Path(out_dir) / object_id / f"{source}.npz"
    if path.exists():
        try:
            old = load_npz(path)
            if set(old) == set(_LABEL_KEYS) and str(old["fingerprint"]) == digest:
                return _summary(object_id, kind, source, old, digest, None, None)
        except InputError:
            log.warning("%s: unreadable, recomputing", path)
    arrays, coarse_error, seconds = label_cloud(points, normals, com, mass, config)
    save_npz(path, **arrays, fingerprint=np.array(digest))
    return _summary(object_id, kind, source, arrays, digest, coarse_error, seconds)


def _prune(out_dir: Path, ids: set[str]) -> None:
    """Delete labels of objects no longer listed and stray files (e.g. of a killed run)."""
    if not out_dir.exists():
        return
    keep = {f"{s}.npz" for s in SOURCES}
    for entry in out_dir.iterdir():
        if entry.is_dir() and entry.name in ids:
            for f in entry.iterdir():
                if f.name not in keep:
                    shutil.rmtree(f) if f.is_dir() else f.unlink()
        else:
            shutil.rmtree(entry) if entry.is_dir() else entry.unlink()


async def _handshake(address: str) -> None:
    """Open and close one dask comm to ``address`` within ``SERVICE_TIMEOUT``, handshake included
    (dask's own ``connect`` times the connection but waits for the handshake without a limit, so
    a scheduler that accepts and never answers would hang the stage)."""
    from distributed.comm import connect
    from distributed.security import Security

    comm = await asyncio.wait_for(connect(address, timeout=SERVICE_TIMEOUT,
                                          **Security().get_connection_args("client")),
                                  SERVICE_TIMEOUT)
    await comm.close()


@contextlib.contextmanager
def _backend(backend: str, scheduler: str, n_jobs: int) -> Iterator[None]:
    """joblib's parallel config for ``loky`` or ``dask`` (a Client on scheduler, or local)."""
    if backend == "loky":
        with joblib.parallel_config(backend="loky", n_jobs=n_jobs):
            yield
        return
    check_value("label.backend", backend, RULES["label.backend"], PARAMS_NAME)
    from dask.distributed import Client, LocalCluster

    with contextlib.ExitStack() as stack:
        if scheduler:
            try:
                asyncio.run(_handshake(scheduler))
                client = stack.enter_context(Client(scheduler, timeout=SERVICE_TIMEOUT))
            except (OSError, ValueError, TypeError) as exc:  # TimeoutError is an OSError
                reason = str(exc).splitlines()[0] if str(exc) else "no answer"
                raise InputError(PARAMS_NAME, f"label.scheduler: no dask scheduler at "
                                              f"{scheduler!r} within {SERVICE_TIMEOUT:g} s: "
                                              f"{reason}") from None
        else:
            workers = joblib.cpu_count() if n_jobs == -1 else n_jobs  # -1: every core, as joblib
            cluster = stack.enter_context(LocalCluster(n_workers=workers, threads_per_worker=1,
                                                       dashboard_address=None))
            client = stack.enter_context(Client(cluster))
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        with joblib.parallel_config(backend="dask", n_jobs=n_workers):
            yield


def direction_set_error(summaries: list[dict[str, Any]], objects_dir: Path, keypoints_dir: Path,
                        config: StabilityConfig) -> dict[str, Any]:
    """|S_n / S_large - 1| of each kind's first best pair: the estimator's error at n directions.

    S_large uses REFERENCE_DIRECTIONS directions of the same quasi-random sequence.
    """
    large = direction_set(REFERENCE_DIRECTIONS)
    errors = {}
    for kind in KINDS:
        row = next((r for r in summaries if r["kind"] == kind and r["best_S"] > 0), None)
        if row is None:
            continue
        _, points, normals = read_keypoints(keypoints_dir / row["id"] / f"{row['source']}.npy")
        com, mass, _ = read_meta(objects_dir / row["id"] / "meta.json")
        i, j = load_npz(Path(row["path"]))["best_pair"]
        radius = object_radius(points, com, None)
        args = (points[i], normals[i], points[j], normals[j])
        kw = dict(center=com, mass=mass, config=config, radius=radius)
        s_n = pair_stability(*args, **kw, directions=direction_set(config.n_directions))
        s_large = pair_stability(*args, **kw, directions=large)
        errors[kind] = abs(s_n / s_large - 1.0)
    values = list(errors.values())
    return {"reference_directions": REFERENCE_DIRECTIONS, "by_shape": errors,
            "median": float(np.median(values)) if values else None,
            "max": float(np.max(values)) if values else None}


def _coarse_summary(summaries: list[dict[str, Any]], config: StabilityConfig) -> dict[str, Any]:
    """Median and 95th percentile of the prefix estimates' errors, per refinement level."""
    rows = [e for r in summaries for e in r["coarse_error"] or []]
    out: dict[str, Any] = {"pairs": len(rows), "full_directions": config.n_directions}
    errors = np.array(rows, dtype=float).reshape(len(rows), len(mconfig.REFINE_LEVELS) - 1)
    for level, (count, _) in enumerate(mconfig.REFINE_LEVELS[:-1]):
        column = errors[:, level]
        out[f"directions_{count}"] = {
            "median": float(np.median(column)) if len(column) else None,
            "p95": float(np.percentile(column, 95)) if len(column) else None}
    return out


def _metrics(summaries: list[dict[str, Any]], wall: float, config: StabilityConfig,
             group: Mapping[str, Any], direction_error: dict[str, Any]) -> dict[str, Any]:
    seconds = np.array([r["seconds"] for r in summaries if r["seconds"] is not None])
    by_kind = {k: [r for r in summaries if r["kind"] == k] for k in KINDS}
    return {
        "clouds": len(summaries),
        "computed": sum(not r["skipped"] for r in summaries),
        "wall_seconds": wall,
        "n_jobs": int(group.get("n_jobs", 1)), "backend": group.get("backend", "loky"),
        "seconds_per_cloud": {"median": float(np.median(seconds)) if len(seconds) else None,
                              "total": float(seconds.sum()), "timed": int(len(seconds))},
        "holding_fraction": {k: float(np.mean([r["holding"] for r in rows]))
                             for k, rows in by_kind.items() if rows},
        "mean_best_S": {k: float(np.mean([r["best_S"] for r in rows]))
                        for k, rows in by_kind.items() if rows},
        "coarse_error": _coarse_summary(summaries, config),
        "direction_set_error": direction_error,
    }


def _read_times(path: Path | None) -> dict[str, dict[str, Any]]:
    """The time record (``{"<id>/<source>": {"fingerprint", "seconds", "coarse_error"}}``);
    empty where there is none or it is unreadable, and without its entries that are not
    well formed (:func:`_well_formed_time`), with a warning: it is only a measurement, and a
    cloud without one is timed when it is next computed."""
    if path is None or not path.exists():
        return {}
    try:
        record = load_json(path)
    except InputError:
        log.warning("%s: unreadable time record, starting a new one", path)
        return {}
    if not isinstance(record, dict):
        log.warning("%s: not a time record (a JSON object), starting a new one", path)
        return {}
    kept = {key: entry for key, entry in record.items() if _well_formed_time(entry)}
    if len(kept) < len(record):
        log.warning("%s: dropped %d malformed entries of the time record", path,
                    len(record) - len(kept))
    return kept


def _well_formed_time(entry: Any) -> bool:
    """Whether ``entry`` has a string fingerprint, a finite non-negative ``seconds`` and, as
    ``coarse_error``, null or rows of one finite error per refinement level."""
    if not (isinstance(entry, dict) and isinstance(entry.get("fingerprint"), str)
            and "coarse_error" in entry):
        return False
    seconds, rows = entry.get("seconds"), entry["coarse_error"]
    if not (finite_number(seconds) and seconds >= 0):
        return False
    if rows is None:
        return True
    if not isinstance(rows, list):
        return False
    try:
        errors = np.asarray(rows, dtype=float)
    except (TypeError, ValueError):  # ragged rows, or not numbers
        return False
    width = len(mconfig.REFINE_LEVELS) - 1
    return errors.size == 0 or (errors.ndim == 2 and errors.shape[1] == width
                                and bool(np.all(np.isfinite(errors))))


def _timed(row: dict[str, Any], times: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """``row`` with its time and coarse errors: measured now, or from the record when its
    fingerprint matches; the record is updated with what was measured now."""
    key = f"{row['id']}/{row['source']}"
    if row["seconds"] is not None:
        times[key] = {k: row[k] for k in ("fingerprint", "seconds", "coarse_error")}
    elif times.get(key, {}).get("fingerprint") == row["fingerprint"]:
        row = {**row, "seconds": times[key]["seconds"], "coarse_error": times[key]["coarse_error"]}
    return row


def label_dataset(objects_dir: str | Path, keypoints_dir: str | Path, out_dir: str | Path,
                  metrics_path: str | Path, figures_dir: str | Path | None,
                  group: Mapping[str, Any], times_path: str | Path | None = None
                  ) -> dict[str, Any]:
    """Run the stage: label every listed object and source, write metrics and figures.

    group : the ``label`` params group; times_path : the time record kept across resumed runs
    (None: keep none, time only what this run computes). Returns the metrics dict.
    """
    objects_dir, keypoints_dir, out_dir = Path(objects_dir), Path(keypoints_dir), Path(out_dir)
    config = StabilityConfig.from_params(group)
    objects = [(o["id"], o["kind"]) for o in read_index(objects_dir / "index.json")]
    _prune(out_dir, {oid for oid, _ in objects})
    tasks = [(oid, source) for oid, _ in objects for source in SOURCES]
    n_jobs = int(group.get("n_jobs", 1))
    start = time.perf_counter()
    with _backend(str(group.get("backend", "loky")), str(group.get("scheduler") or "").strip(), n_jobs):
        results = joblib.Parallel(return_as="generator")(
            joblib.delayed(label_one)(oid, source, str(objects_dir), str(keypoints_dir),
                                      str(out_dir), config) for oid, source in tasks)
        times_path = None if times_path is None else Path(times_path)
        times = _read_times(times_path)
        summaries = []
        for row in tqdm(results, total=len(tasks), desc="label", unit="cloud", disable=None):
            summaries.append(_timed(row, times))
            if times_path is not None and not row["skipped"] and (
                    sum(not r["skipped"] for r in summaries) % TIMES_FLUSH_EVERY == 0):
                save_json(times_path, times)
    wall = time.perf_counter() - start
    if times_path is not None:
        listed = {f"{oid}/{source}" for oid, source in tasks}
        save_json(times_path, {k: v for k, v in times.items() if k in listed})
    for row in summaries:
        row["path"] = str(out_dir / row["id"] / f"{row['source']}.npz")
    direction_error = direction_set_error(summaries, objects_dir, keypoints_dir, config)
    metrics = _metrics(summaries, wall, config, group, direction_error)
    save_json(metrics_path, metrics)
    if figures_dir is not None:
        from stablegrasp.plots.labels import label_figures

        label_figures(summaries, keypoints_dir, Path(figures_dir))
    return metrics


def hull_mass_properties(points: np.ndarray, density: float, source: str | Path | None
                         ) -> tuple[np.ndarray, float]:
    """(centre of mass (3,), mass) of a user's cloud: the convex hull's volume centroid, and
    its volume x density. points : (n, 3). A flat or too small cloud is an InputError."""
    from scipy.spatial import ConvexHull, QhullError
    from trimesh.triangles import mass_properties

    flat = "the cloud is flat: its convex hull has no volume"
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):  # qhull's own message is a page long
        raise InputError(source, flat) from None
    # qhull's facets (f, 3, 3) come in no consistent winding: turn each to its outward normal.
    facets = hull.points[hull.simplices]
    winding = np.cross(facets[:, 1] - facets[:, 0], facets[:, 2] - facets[:, 0])
    inward = np.einsum("fi,fi->f", winding, hull.equations[:, :3]) < 0
    facets[inward] = facets[inward][:, ::-1]
    with np.errstate(invalid="ignore", divide="ignore"):  # a flat hull divides by its volume 0
        solid = mass_properties(facets, skip_inertia=True)
    volume = float(solid.volume)
    if not (np.isfinite(volume) and volume > 0):
        raise InputError(source, flat)
    return np.asarray(solid.center_mass, dtype=np.float64), volume * density


def label_user_cloud(points: np.ndarray, normals: np.ndarray | None, params: Mapping[str, Any],
                     source: str | Path, top: int) -> dict[str, Any]:
    """Keypoints, centre of mass, mass and the best ``top`` pairs of a user's cloud.

    points : (n, 3) float64; normals : (n, 3) float64 outward, or None to estimate them
    (:func:`stablegrasp.sensing.estimate_normals`); params : the whole params.yaml (its
    ``keypoints``, ``generate.density``, ``label`` and ``base.seed``); source : names the cloud
    in errors. Everything is computed on the cloud's distinct points in their canonical order
    (:func:`stablegrasp.loader.canonical_rows`; a repeated point keeps its first row's normal),
    and the keypoints are chosen as the pipeline chooses them, with one random stream of
    ``base.seed`` for every cloud: the same points under any name, in any order, any of them
    repeated, or moved give the same keypoints and the same S. Returns a JSON-ready dict; each
    pair carries its ``width`` (m), whether its S is ``exact`` (on the full direction set; else
    the traversal's prefix estimate) and its points' ``indices``, rows of ``points``.
    """
    from stablegrasp.keypoints import select_keypoints
    from stablegrasp.loader import canonical_rows
    from stablegrasp.params import rng

    config = StabilityConfig.from_params(params["label"])
    kp = params["keypoints"]
    rows = canonical_rows(points)
    distinct = points[rows]
    count = min(int(kp["count"]), len(rows))
    if count < 2:
        raise InputError(source, "the cloud needs at least 2 distinct points")
    if normals is None:
        from stablegrasp.sensing import estimate_normals

        with about(source):
            normals = estimate_normals(distinct)
    else:
        normals = normals[rows]
    # One stream for every cloud, not one by its path or contents: the sampling's first pick is
    # an index, of the canonical order.
    chosen = select_keypoints(distinct, normals, count, kp["method"],
                              rng(params["base"]["seed"], "keypoints", "cli"),
                              float(kp["normal_weight"]))
    com, mass = hull_mass_properties(distinct, float(params["generate"]["density"]), source)
    kpts, knrm, kept = distinct[chosen], normals[chosen], rows[chosen]
    labels = object_labels(kpts, knrm, center=com, mass=mass, config=config)
    iu, ju = np.triu_indices(len(kpts), 1)
    best = np.argsort(-labels.S[iu, ju], kind="stable")[:top]
    pairs = []
    for k in best:
        i, j = int(iu[k]), int(ju[k])
        pairs.append({"keypoints": [i, j], "indices": [int(kept[i]), int(kept[j])],
                      "S": float(labels.S[i, j]), "epsilon": float(labels.epsilon[i, j]),
                      "force_closure": bool(labels.force_closure[i, j]),
                      "width": float(np.linalg.norm(kpts[i] - kpts[j])),
                      "exact": bool(labels.refined[i, j]),
                      "p1": kpts[i].tolist(), "n1": knrm[i].tolist(),
                      "p2": kpts[j].tolist(), "n2": knrm[j].tolist()})
    return {"cloud": str(source), "points": int(len(points)), "keypoints": int(len(kpts)),
            "center_of_mass": com.tolist(), "mass": mass,
            "pairs_holding": int(np.count_nonzero(labels.S[iu, ju] > 0)), "pairs": pairs}
