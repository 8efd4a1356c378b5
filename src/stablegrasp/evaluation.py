"""The evaluate stage: how stable the predictor's grasps are against the analytic traversal's best.

For each test object (``models/split.json``) the predictor runs on the object's cloud
(``train.cloud_source``). Its top grasp's contacts are snapped to the mesh surface (trimesh's
closest point) and take the contact normals a flat pad meets there (the face's normal, or on an
edge the direction of its normal cone closest to the grasp axis: :mod:`stablegrasp.surface`,
``predict.edge_tolerance``); their stability S comes
from :func:`stablegrasp.mechanics.pair_stability` with the label params. The reference is computed
the same way, like for like: the best keypoint pairs of the labels (the ``reference_pairs`` highest
S of the label matrix) snapped to the mesh, S by the same function, the largest of them. Their
quotient is the object's **stability ratio** (where no reference pair holds on the mesh: 1 if
the prediction holds, else 0, with a warning); per shape we report its mean and the fraction of
objects at or above ``success_threshold``. The predictor's top grasp is that of its default
order (``predict.refine``: the physics check of :mod:`stablegrasp.refinement`); the network's
own top grasp (its classifier's order) is scored beside it (``*_network``), and so is the check
on the horizontal lines through the centre of mass alone, without the network's candidates
(``*_centroid``), so the report shows what each part contributes.

Beside it, L2G's rule-based figures: a predicted grasp succeeds when its centre lies within
``rule_distance`` of a positive ground-truth grasp's centre and its hand frame within
``rule_angle_deg`` of that grasp's (the smaller angle over the hand's half turn, so the order of
c1 and c2 does not matter). The ground truth is the training's own
(:func:`stablegrasp.model.targets.grasp_targets`: label S / S_max at least
``train.positive_ratio``, each with its collision-free approach closest to straight down). The
rule success is that rate over the top grasps, the coverage the fraction of positives matched by
some candidate. Latency is the median time of :meth:`Predictor.predict` over the test clouds on
one core (:func:`~stablegrasp.inference.one_core`), with and without the check.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import trimesh
from tqdm import tqdm

from stablegrasp.errors import InputError
from stablegrasp.grasp import Grasp
from stablegrasp.inference import Predictor, one_core
from stablegrasp.layout import StagePaths, read_keypoints, read_labels, read_meta, read_split
from stablegrasp.mechanics import StabilityConfig, object_radius, pair_stability
from stablegrasp.model.losses import rotation_angle
from stablegrasp.model.targets import grasp_targets
from stablegrasp.params import PARAMS_NAME
from stablegrasp.plots.common import save_figure
from stablegrasp.plots.predictor import draw_examples, draw_stability_ratios
from stablegrasp.refinement import RefinementConfig
from stablegrasp.shapes import KINDS
from stablegrasp.sim.inputs import load_mesh
from stablegrasp.storage import atomic_path, load_npy, save_json
from stablegrasp.surface import snap_pair

log = logging.getLogger(__name__)

#: Grasps drawn per object in the examples figure.
EXAMPLE_GRASPS = 5
#: The per-object table's columns (``dvc plots``), in order.
OBJECT_COLUMNS = ("object", "kind", "s_predicted", "s_network", "s_centroid", "s_reference",
                  "s_label_best", "stability_ratio", "stability_ratio_network",
                  "stability_ratio_centroid", "rule_success", "coverage", "candidates")
#: The three orders the evaluation scores: the predictor's (as configured), the network's own
#: (its classifier's, no check) and the check on the centroid lines alone (no network).
MODES = ("", "_network", "_centroid")


@dataclass(frozen=True)
class EvaluationConfig:
    """The ``evaluate`` params group, plus the ``train`` keys it shares.

    top : grasps per object the rule success counts (the stability ratio always takes the first).
    success_threshold : a stability ratio at least this is a success (success@0.9).
    reference_pairs : how many of the labels' best keypoint pairs make the reference.
    rule_distance : metres; rule_angle_deg : degrees (L2G's 25 mm and 30 deg).
    edge_tolerance : metres; a snapped contact this close to an edge or vertex takes its normal
        from the normal cone there (:mod:`stablegrasp.surface`): ``predict.edge_tolerance``, the
        one reach of the contact model, which the simulate stage and the physics check share.
    positive_ratio : ground-truth positives have S / S_max at least this (``train``).
    cloud_source : the clouds the network sees (``train``).
    """

    top: int = 1
    success_threshold: float = 0.9
    reference_pairs: int = 5
    rule_distance: float = 0.025
    rule_angle_deg: float = 30.0
    edge_tolerance: float = RefinementConfig.edge_tolerance
    positive_ratio: float = 0.9
    cloud_source: str = "stitched"

    @classmethod
    def from_params(cls, params: dict) -> "EvaluationConfig":
        """From the whole params dict: the ``evaluate`` group, ``train``'s shared keys and
        ``predict.edge_tolerance``."""
        group = params.get("evaluate") or {}
        train = params.get("train") or {}
        shared = {"positive_ratio": train.get("positive_ratio", cls.positive_ratio),  # read
                  "cloud_source": train.get("cloud_source", cls.cloud_source),  # where they
                  "edge_tolerance": RefinementConfig.from_params(params).edge_tolerance}  # belong
        unknown = set(group) - ({f.name for f in dataclasses.fields(cls)} - set(shared))
        if unknown:
            raise InputError(PARAMS_NAME, f"unknown evaluate keys: {sorted(unknown)}")
        return cls(**group, **shared)

    @property
    def success_key(self) -> str:
        return f"success_at_{self.success_threshold:g}"


class Paths(StagePaths):
    """Where the evaluate stage reads and writes: metrics ``predictor.json``."""

    @classmethod
    def under(cls, root: Path, stage: str = "predictor") -> "Paths":
        return super().under(root, stage)


def mesh_pair_stability(mesh: trimesh.Trimesh, c1: np.ndarray, c2: np.ndarray, *, center: np.ndarray,
                        mass: float, config: StabilityConfig, radius: float,
                        edge_tolerance: float) -> float:
    """S of the two contacts ``c1``, ``c2`` ``(3,)`` once snapped to ``mesh``, with the contact
    normals of :func:`stablegrasp.surface.snap_pair`.

    radius : the object radius that ``torque_length="object_radius"`` takes (metres);
    edge_tolerance : metres, a contact this close to an edge or vertex is on it.
    """
    points, normals = snap_pair(mesh, c1, c2, edge_tolerance)
    return float(pair_stability(points[0], normals[0], points[1], normals[1], center=center,
                                mass=mass, config=config, radius=radius))


def stability_ratio(s_predicted: float, s_reference: float) -> float:
    """``s_predicted / s_reference``; with a zero reference, 1 if the prediction holds, else 0."""
    if s_reference > 0.0:
        return s_predicted / s_reference
    return 1.0 if s_predicted > 0.0 else 0.0


def rule_matches(predicted: list[Grasp], positives: list[Grasp], distance: float,
                 angle_deg: float) -> np.ndarray:
    """``(m, p)`` bool: predicted grasp i within ``distance`` (metres, between the centres) and
    ``angle_deg`` (between the hand frames, modulo the hand's half turn) of positive j."""
    def frames(grasps):
        return torch.from_numpy(np.array([g.rotation for g in grasps]).reshape(-1, 3, 3))

    gap = np.linalg.norm(np.array([g.center for g in predicted]).reshape(-1, 1, 3)
                         - np.array([g.center for g in positives]).reshape(1, -1, 3), axis=2)
    angle = rotation_angle(frames(predicted)[:, None], frames(positives)[None]).numpy()
    return (gap <= distance) & (angle <= np.radians(angle_deg))


def rule_scores(predicted: list[Grasp], positives: list[Grasp], top: int,
                config: EvaluationConfig) -> tuple[float, float]:
    """``(success over the first top of predicted, coverage of positives by all of predicted)``;
    ``predicted`` best first."""
    if not predicted or not positives:
        return 0.0, 0.0
    matches = rule_matches(predicted, positives, config.rule_distance, config.rule_angle_deg)
    return float(matches[:top].any(axis=1).mean()), float(matches.any(axis=0).mean())


def reference_pairs(S: np.ndarray, count: int) -> np.ndarray:
    """``(r, 2)`` int: the ``count`` keypoint pairs (i < j) of highest S, best first (r <= count)."""
    i, j = np.triu_indices(len(S), k=1)
    order = np.argsort(-S[i, j], kind="stable")[:count]
    return np.column_stack([i[order], j[order]])


def positive_grasps(S: np.ndarray, keypoints: np.ndarray, cloud: np.ndarray,
                    ratio: float) -> list[Grasp]:
    """The training's positive ground-truth grasps of one object, with their approach angles.

    S : (n, n) label stability; keypoints : (n, 3); cloud : (N, 3) the object's points.
    """
    # No negatives are asked for (at most 0), so the random stream is never drawn from.
    targets = grasp_targets(S, keypoints, cloud, ratio, 0.0, 0, np.random.default_rng(0))
    return [Grasp(c1=keypoints[a], c2=keypoints[b], theta=float(t))
            for (a, b), t in zip(targets.positives, targets.positive_theta)]


def evaluate_object(oid: str, predictor: Predictor, lines_only: Predictor, paths: Paths,
                    config: EvaluationConfig, stability_config: StabilityConfig
                    ) -> tuple[dict, list[Grasp], np.ndarray, tuple[float, float]]:
    """One test object: ``(record, grasps best first, cloud (n, 3), predict seconds)``.

    The grasps are the predictor's as configured (``predict.refine``); the record also holds the
    network's own top grasp (``refine=False``) and the top grasp of ``lines_only`` (the same
    model with ``predict.network_candidates`` off), and the seconds are those of the first two
    calls. The object radius of the torque length is taken over the keypoints, as the labels
    take it.
    """
    center, mass, kind = read_meta(paths.objects / oid / "meta.json")
    mesh = load_mesh(paths.objects / oid / "mesh.obj")
    cloud = load_npy(paths.objects / oid / f"{config.cloud_source}.npy").T.astype(np.float64)
    _, points, _ = read_keypoints(paths.keypoints / oid / f"{config.cloud_source}.npy")
    S = read_labels(paths.labels / oid / f"{config.cloud_source}.npz", len(points))["S"]
    radius = object_radius(points, center, None)

    start = time.perf_counter()
    grasps = predictor.predict(cloud, top=None)
    middle = time.perf_counter()
    network = predictor.predict(cloud, top=1, refine=False)
    seconds = (middle - start, time.perf_counter() - middle)
    centroid = lines_only.predict(cloud, top=1, refine=True)

    def s_of(c1, c2):
        return mesh_pair_stability(mesh, c1, c2, center=center, mass=mass,
                                   config=stability_config, radius=radius,
                                   edge_tolerance=config.edge_tolerance)

    s_reference = max(s_of(points[a], points[b]) for a, b in reference_pairs(S, config.reference_pairs))
    if s_reference == 0.0:
        log.warning("%s: none of the labels' best %d pairs holds on the mesh; its ratio is 1 if "
                    "the prediction holds, else 0", oid, config.reference_pairs)
    s_predicted = s_of(grasps[0].c1, grasps[0].c2) if grasps else 0.0
    s_network = s_of(network[0].c1, network[0].c2) if network else 0.0
    s_centroid = s_of(centroid[0].c1, centroid[0].c2) if centroid else 0.0
    positives = positive_grasps(S, points, cloud, config.positive_ratio)
    success, coverage = rule_scores(grasps, positives, config.top, config)
    record = {"object": oid, "kind": kind, "s_predicted": s_predicted,
              "s_network": s_network, "s_centroid": s_centroid, "s_reference": s_reference,
              "s_label_best": float(S.max()),
              "stability_ratio": stability_ratio(s_predicted, s_reference),
              "stability_ratio_network": stability_ratio(s_network, s_reference),
              "stability_ratio_centroid": stability_ratio(s_centroid, s_reference),
              "rule_success": success, "coverage": coverage, "candidates": len(grasps)}
    return record, grasps, cloud, seconds


def summarise(records: list[dict], latencies: list[tuple[float, float]],
              config: EvaluationConfig) -> dict:
    """The metrics file: per shape of :data:`KINDS` the means, and the median latencies in ms
    (``latency_ms``: the predictor as configured; ``latency_network_ms``: the network alone)."""
    metrics: dict = {}
    for kind in KINDS:
        rows = [r for r in records if r["kind"] == kind]
        entry: dict = {"objects": len(rows)}
        for mode in MODES:
            ratios = np.array([r[f"stability_ratio{mode}"] for r in rows], dtype=np.float64)
            entry[f"stability_ratio{mode}"] = float(ratios.mean()) if len(rows) else None
            if not mode:
                entry["stability_ratio_median"] = float(np.median(ratios)) if len(rows) else None
            entry[f"{config.success_key}{mode}"] = \
                float((ratios >= config.success_threshold).mean()) if len(rows) else None
        entry["rule_success"] = float(np.mean([r["rule_success"] for r in rows])) if rows else None
        entry["coverage"] = float(np.mean([r["coverage"] for r in rows])) if rows else None
        metrics[kind] = entry
    metrics["latency_ms"] = float(np.median([a for a, _ in latencies]) * 1e3) if latencies else None
    metrics["latency_network_ms"] = float(np.median([b for _, b in latencies]) * 1e3) if latencies else None
    return metrics


def write_objects_csv(path: Path, records: list[dict]) -> None:
    """The per-object table (``dvc plots``), atomically; floats to 6 significant digits."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(OBJECT_COLUMNS)
    for r in records:
        writer.writerow([f"{r[c]:.6g}" if isinstance(r[c], float) else r[c] for c in OBJECT_COLUMNS])
    with atomic_path(path, ".csv") as tmp:
        tmp.write_text(buffer.getvalue(), encoding="utf-8")


def evaluate(params: dict, paths: Paths, model: Path | None = None) -> dict:
    """Run the stage: evaluate every test object, write the metrics, table and figures.

    params : the whole params dict (``base``, ``label``, ``train``, ``evaluate``).
    model : the ``l2g.pt`` to evaluate (default ``paths.models / "l2g.pt"``).
    Returns the metrics written to ``paths.metrics``.
    """
    config = EvaluationConfig.from_params(params)
    stability_config = StabilityConfig.from_params(params["label"])
    test_ids = read_split(paths.models / "split.json")["test"]
    predictor = Predictor.load(model or paths.models / "l2g.pt", params=params)
    lines_only = predictor.with_refinement(network_candidates=False)
    records, latencies, examples = [], [], {}
    with one_core():
        for oid in tqdm(test_ids, desc="evaluate", unit="object", disable=None):
            record, grasps, cloud, seconds = evaluate_object(oid, predictor, lines_only, paths,
                                                             config, stability_config)
            records.append(record)
            latencies.append(seconds)
            examples.setdefault(record["kind"], (oid, cloud, grasps[:EXAMPLE_GRASPS]))
    metrics = summarise(records, latencies, config)
    save_json(paths.metrics, metrics)
    paths.figures.mkdir(parents=True, exist_ok=True)
    write_objects_csv(paths.figures / "objects.csv", records)
    series = {name: {k: [r[key] for r in records if r["kind"] == k] for k in KINDS
                     if any(r["kind"] == k for r in records)}
              for name, key in (("network alone", "stability_ratio_network"),
                                ("centroid lines + check, no network", "stability_ratio_centroid"),
                                ("network + physics check", "stability_ratio"))}
    save_figure(draw_stability_ratios(series, config.success_threshold),
                paths.figures / "stability_ratio.png")
    save_figure(draw_examples(examples), paths.figures / "examples.png")
    return metrics
