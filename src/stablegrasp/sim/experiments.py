"""The ``simulate`` stage: critical ball masses of four grasps per test object, the validity of S,
and Fig. 10 of the paper.

* **Objects.** Per shape, the first ``objects_per_shape`` test objects of ``models/split.json``
  (in its order); without a split, a seeded choice per shape (``rng(seed, "simulate", kind)``)
  from ``data/objects/index.json``, logged as such.
* **Four grasps** per object (``grasps``): network (null when there is no ``models/l2g.pt``; a
  model that does not load is an error), analytic best, intuitive, random antipodal. Per shape
  the medians over the objects, of the critical mass and of S (the model's verdict on the same
  grasps: keypoint pairs are a sample of the surface, so on a round object the intuitive pinch
  can score above the best pair).
* **Validity.** ``validity_grasps`` keypoint pairs per shape that the Panda can execute, at
  evenly spaced ranks of S (a rank whose pair it cannot execute takes the nearest rank's that it
  can, up to ``VALIDITY_TRIES`` pairs: a grasp the Panda cannot execute says nothing about S),
  shared out over the shape's first ``validity_objects`` objects (default 1: many grasps of one
  object, as ``../shared/design/evaluation.md`` asks, since S compares grasps within one object
  and the critical mass also follows the object's mass; an object with fewer such pairs than
  its share passes the rest to the next test object); Spearman's rho with the critical mass
  (within each object, pooled over the objects weighted by their grasps) of S, with its 95 %
  bootstrap interval (grasps resampled within each object: a few dozen grasps leave rho far
  from exact), and, beside it, of the Ferrari-Canny epsilon and, with ``literal_measure``
  on, of the paper's literal measure (``mechanics.literal_pair_stability``: a 6-D convex hull
  of 2 000 points a pair, about a fifth of the stage's time, so off by default to keep the
  stage in its 10 minutes on the slowest two-core machine seen; ``spearman_literal`` is then
  null), so the report shows which of them predicts the physics best. Beside them, measures
  that need the simulation: S at the contacts the pads actually made (``S_gripped``: flat
  pads meet the object where its normal lies along the closing axis, so this is S of the
  grasp the hand executed, not of the one planned); the
  model's capacity against the knock itself (``knock_capacity``: how large a push the model says
  the pair resists along the wrench the ball applied, one ray of the domain S integrates over),
  which shows how much of the gap is the single direction the knock tests; and that capacity at
  the pads' contacts (``knock_capacity_gripped``); and, as physical checks on what S leaves
  out, how far the centre of mass hangs below the grasp line (``hang_depth``) and the object's
  moment of inertia about it (``spin_inertia``). How the validity grasps gave way (``failure``
  of ``sim.FAILURES``: slip, spin about the grasp axis, tilt across it) is counted per shape.
  S and epsilon are the model's (``mechanics.pair_labels``) on the snapped contacts, with the
  object radius taken over the keypoints as the labels take it.
* **The model's gate.** ``zero_grasps`` keypoint pairs per shape that the labels score S = 0
  (``grasp_sets.zero_candidates``, on the validity objects, shared out as the validity grasps
  are): the fraction held after the lift and the median critical mass beside those of the
  validity grasps (S > 0), and Spearman's rho over both sets together (``spearman_with_zero``).
* **Fig. 10.** The paper's five boxes (``FIG10``), each grasped from above through its centroid
  across its shorter and across its longer horizontal side; S from the box's exact faces, and
  beside them how each grasp gave way, the box's moment of inertia about its grasp line and
  how many contact points each pad had.
* **The issue's claims** checked on these figures (``claims``): Fig. 10's ordering, rho at least
  ``SPEARMAN_CLAIM`` on every shape, the network at ``NETWORK_CLAIM`` of the analytic best and
  above the intuitive grasp, with the bisection's resolution (``critical_mass.resolution``).
* **Repeats.** One critical mass moves with a nanometre of the contacts (``critical_mass``).
  With ``repeats`` above 1 every grasp is bisected that many times, the first as planned and
  each other with both contacts moved by ``jitter_um`` micrometres in random directions
  (``critical_mass.moved_contacts``, seeded by ``rng(seed, "simulate", "repeats")``), and
  every figure is taken of each grasp's median run (``critical_mass.median_run``), whole: how
  it gave way, where the pads held. Beside rho, per shape, how alike the runs rank the
  validity grasps (``spearman_between_runs``: the median over pairs of runs of rho between
  their critical masses) and a validity grasp's spread (``critical_mass_sd``: the median of
  its standard deviation over the runs, kg), both over the validity grasps the Panda executed
  in every run, and null with one run. S and epsilon stay the planned pair's.
* Every bisection, and the literal measure of every validity pair when taken, runs in a
  joblib worker (``n_jobs``), results in input order, so the output is the same for any
  number of workers.

``reports/metrics/simulate.json``: ``{"<shape>": {"network", "analytic_best", "intuitive",
"random": kg (medians), "network_S", ... (their median S), "spearman",
"spearman_interval": [low, high], "spearman_epsilon", "spearman_literal", "spearman_gripped",
"spearman_knock", "spearman_knock_gripped", "spearman_hang", "spearman_spin_inertia",
"validity_grasps", "validity_on_objects", "validity_failures": {"slip", "spin", "tilt": count},
"infeasible", "zero_grasps", "validity_held", "zero_held", "validity_critical_mass",
"zero_critical_mass", "spearman_with_zero", "spearman_between_runs", "critical_mass_sd", ...},
"fig10": [{"index", "size", "short": {...}, "long": {...}, "paper": {...}}],
"runs": {"repeats", "jitter": m}, "claims": {"resolution", "fig10", "spearman", "network"}}``
(``claims``); figures under ``reports/figures/simulate/`` (with ``grasps.csv``: every simulated
grasp, its S, epsilon and literal measure, its critical mass and how the grasp gave way, where
its pads held and at how many contact points each, and every run's critical mass).
"""

from __future__ import annotations

import csv
import io
import itertools
import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from joblib import Parallel, delayed
from tqdm import tqdm

from stablegrasp.errors import InputError
from stablegrasp.grasp import Grasp, approach_angles
from stablegrasp.layout import (StagePaths, check_meta, read_index, read_keypoints, read_labels,
                                read_split)
from stablegrasp.mechanics import StabilityConfig, object_radius
from stablegrasp.params import JITTER_UM, PARAMS_NAME, RULES, STAGE_COUNTS, check_value, rng
from stablegrasp.shapes import KINDS
from stablegrasp.sim import FAILURES, GRASP_NAMES, grasps as grasp_sets
from stablegrasp.sim.critical_mass import (CriticalMass, critical_mass, median_run,
                                           moved_contacts, resolution)
from stablegrasp.sim.inputs import load_mesh
from stablegrasp.sim.scene import SimConfig, SimObject, box_mesh
from stablegrasp.sim.trial import choose_approach, first_feasible, run_trial
from stablegrasp.storage import atomic_path, load_json, load_npy, save_json

log = logging.getLogger(__name__)

#: Fig. 10 of the paper: index, size [lx, ly, lz] (m), critical mass shorter / longer span (kg).
FIG10 = (
    (1, (0.03, 0.02, 0.06), 2.31, 2.61),
    (2, (0.06, 0.04, 0.06), 2.62, 5.28),
    (3, (0.05, 0.01, 0.06), 2.72, 2.97),
    (4, (0.05, 0.07, 0.06), 1.57, 3.55),
    (5, (0.03, 0.02, 0.10), 2.43, 2.60),
)
#: The measures of every grasp beside S, epsilon and the literal measure, filled in once it is
#: simulated (most need where the pads held or where the ball struck): its column and the metric
#: of its Spearman rho with the critical mass.
MEASURE_COLUMNS = (("S_gripped", "spearman_gripped"), ("knock_capacity", "spearman_knock"),
                   ("knock_capacity_gripped", "spearman_knock_gripped"),
                   ("hang_depth", "spearman_hang"), ("spin_inertia", "spearman_spin_inertia"))
#: Pairs tried per rank of S for a validity grasp the Panda can execute (``first_feasible``).
VALIDITY_TRIES = 8
#: The issue's claims (``claims``): rho(S, critical mass) at least this on every shape; the
#: network's critical mass at least this share of the analytic best's (and above the intuitive).
SPEARMAN_CLAIM = 0.7
NETWORK_CLAIM = 0.9
#: The bootstrap interval of the validity rho of S: its resamples and confidence level.
BOOTSTRAP_RESAMPLES = 2000
CONFIDENCE = 0.95
#: The Fig. 10 trial drawn as the film strip: box 2, longer span.
FILM_BOX, FILM_SPAN = 2, "long"


class Paths(StagePaths):
    """Where the simulate stage reads and writes: metrics ``simulate.json``."""

    @classmethod
    def under(cls, root: Path, stage: str = "simulate") -> "Paths":
        return super().under(root, stage)


@dataclass(frozen=True)
class Job:
    """One grasp to bisect: its group ("grasp", "validity", "fig10"), kind, name, the object's
    id and index, contacts (3,) snapped with normals (3,), the angles to try, the object radius
    (m) the model takes, and the model's S and epsilon of the pair (and, once
    :func:`literal_measures` has run, for validity pairs the paper's literal measure, else None)."""

    group: str
    kind: str
    name: str
    oid: str
    obj: int
    p1: np.ndarray
    o1: np.ndarray
    p2: np.ndarray
    o2: np.ndarray
    angles: tuple[float, ...]
    radius: float
    S: float
    epsilon: float
    literal: float | None = None


def simulate_grasp(obj: SimObject, p1: np.ndarray, p2: np.ndarray, angles: tuple[float, ...],
                   config: SimConfig) -> dict[str, Any]:
    """The critical mass of the pair at the first feasible approach angle (JSON-ready dict)."""
    theta = choose_approach(obj, p1, p2, list(angles), config)
    if theta is None:
        return {**CriticalMass(0.0, False, False, False, 0).to_json(), "angle": None}
    return {**critical_mass(obj, Grasp(p1, p2, theta), config).to_json(), "angle": theta}


def in_parallel(calls, total: int, desc: str, n_jobs: int) -> list[Any]:
    """Run joblib ``calls`` on ``n_jobs`` workers with a progress bar; results in call order."""
    results = Parallel(n_jobs=n_jobs, return_as="generator")(calls)
    return list(tqdm(results, total=total, desc=desc, unit="grasp", disable=None))


def run_jobs(jobs: list[Job], objects: list[SimObject], config: SimConfig, n_jobs: int
             ) -> list[dict[str, Any]]:
    """Bisect every job in parallel; results in ``jobs`` order."""
    calls = (delayed(simulate_grasp)(objects[j.obj], j.p1, j.p2, j.angles, config) for j in jobs)
    return in_parallel(calls, len(jobs), "simulate", n_jobs)


def jittered(jobs: list[Job], distance: float, gen: np.random.Generator) -> list[Job]:
    """``jobs`` with both contacts of each moved by ``distance`` (m) in random directions of
    ``gen`` (``critical_mass.moved_contacts``), one draw per job in order."""
    return [replace(job, **dict(zip(("p1", "p2"), moved_contacts(job.p1, job.p2, distance, gen))))
            for job in jobs]


def repeated_runs(builder: "_Builder", jobs: list[Job], config: SimConfig, n_jobs: int,
                  repeats: int, distance: float, gen: np.random.Generator
                  ) -> list[list[dict[str, Any]]]:
    """``repeats`` runs of ``jobs`` on ``builder``'s objects, the first as planned and each
    other :func:`jittered` by ``distance`` (m) of ``gen``, all bisected in one parallel pass;
    per run the results in ``jobs`` order, with their :func:`add_measures` (those of the
    contacts that run planned)."""
    plans = [jobs] + [jittered(jobs, distance, gen) for _ in range(repeats - 1)]
    results = run_jobs([j for plan in plans for j in plan], builder.objects, config, n_jobs)
    n = len(jobs)
    return [add_measures(builder, plan, results[k * n:(k + 1) * n]) for k, plan in enumerate(plans)]


def median_results(runs: list[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per grasp, its median run's result (``critical_mass.median_run``, taken whole) of the
    ``runs`` (each in the same grasp order), with ``critical_masses``: every run's, the first
    as planned, and ``executed_in_every_run``: whether the Panda could execute it in each."""
    merged = []
    for per_run in zip(*runs):
        masses = [r["critical_mass"] for r in per_run]
        merged.append({**per_run[median_run(masses)], "critical_masses": masses,
                       "executed_in_every_run": all(r["feasible"] for r in per_run)})
    return merged


def between_runs(rows: list[tuple[Job, dict[str, Any]]]) -> tuple[float | None, float | None]:
    """Of the validity grasps of ``rows`` (jobs and :func:`median_results`) that the Panda
    executed in every run: the median over pairs of runs of the pooled rho between their
    critical masses, and the median of a grasp's standard deviation over the runs (kg, NumPy's
    population one); both None with one run or no such grasp."""
    kept = [(j, r) for j, r in rows if j.group == "validity" and r["executed_in_every_run"]]
    if not kept or len(kept[0][1]["critical_masses"]) < 2:
        return None, None
    masses = np.array([r["critical_masses"] for _, r in kept])  # (grasps, runs)
    objects = [j.oid for j, _ in kept]
    rhos = [pooled_spearman(list(masses[:, a]), list(masses[:, b]), objects)
            for a, b in itertools.combinations(range(masses.shape[1]), 2)]
    rhos = [r for r in rhos if r is not None]
    return (float(np.median(rhos)) if rhos else None), float(np.median(masses.std(axis=1)))


def literal_measures(jobs: list[Job], objects: list[SimObject], stability, n_jobs: int) -> list[Job]:
    """``jobs`` with the paper's literal measure filled in for the validity ones (about a second
    of one core a pair, so in parallel); the measure is deterministic, so any number of workers
    agrees."""
    from stablegrasp.mechanics import literal_pair_stability

    todo = [k for k, j in enumerate(jobs) if j.group == "validity"]
    calls = (delayed(literal_pair_stability)(
        jobs[k].p1, jobs[k].o1, jobs[k].p2, jobs[k].o2, center=objects[jobs[k].obj].center_of_mass,
        mass=objects[jobs[k].obj].mass, config=stability, radius=jobs[k].radius) for k in todo)
    done = list(jobs)
    for k, value in zip(todo, in_parallel(calls, len(todo), "literal measure", n_jobs)):
        done[k] = replace(jobs[k], literal=float(value))
    return done


def test_objects(paths: Paths, per_shape: int, seed: int) -> dict[str, list[str]]:
    """Per kind, the ids of its first ``per_shape`` test objects (see the module docstring)."""
    index = read_index(paths.objects / "index.json")
    kind_of = {o["id"]: o["kind"] for o in index}
    split_file = paths.models / "split.json"
    chosen: dict[str, list[str]] = {}
    if split_file.is_file():
        test = read_split(split_file, kind_of)["test"]
        for kind in KINDS:
            chosen[kind] = [oid for oid in test if kind_of.get(oid) == kind][:per_shape]
        return chosen
    log.warning("%s missing: choosing %d objects per shape at random (seeded)", split_file, per_shape)
    for kind in KINDS:
        ids = sorted(oid for oid, k in kind_of.items() if k == kind)
        pick = rng(seed, "simulate", kind).choice(len(ids), min(per_shape, len(ids)), replace=False)
        chosen[kind] = [ids[i] for i in sorted(pick)]
    return chosen


def _load_predictor(paths: Paths, params: dict[str, Any]):
    from stablegrasp.inference import Predictor

    model = paths.models / "l2g.pt"
    if not model.is_file():
        log.warning("%s missing: no network grasps", model)
        return None
    return Predictor.load(model, params=params)  # a broken model is an InputError


class _Builder:
    """Collects objects and jobs with their model S and epsilon."""

    def __init__(self, stability, fan: tuple[float, ...], edge_tolerance: float,
                 config: SimConfig, n_jobs: int):
        self.stability = stability
        self.fan = fan
        self.edge_tolerance = edge_tolerance
        self.config = config
        self.n_jobs = n_jobs
        self.objects: list[SimObject] = []
        self.ids: list[str] = []
        self.jobs: list[Job] = []

    def add_object(self, oid: str, obj: SimObject) -> int:
        self.ids.append(oid)
        self.objects.append(obj)
        return len(self.objects) - 1

    def add(self, group: str, kind: str, name: str, index: int, mesh: trimesh.Trimesh,
            c1: np.ndarray, c2: np.ndarray, radius: float, first_angle: float | None = None) -> None:
        self._add_snapped(group, kind, name, index, self._snap(mesh, c1, c2), radius, first_angle)

    def _snap(self, mesh: trimesh.Trimesh, c1, c2) -> tuple[np.ndarray, ...]:
        return grasp_sets.snapped_pair(mesh, np.asarray(c1), np.asarray(c2), self.edge_tolerance)

    def _add_snapped(self, group: str, kind: str, name: str, index: int,
                     contacts: tuple[np.ndarray, ...], radius: float,
                     first_angle: float | None) -> None:
        """Append the job of the snapped ``contacts`` (p1, o1, p2, o2) with its S and epsilon."""
        from stablegrasp.mechanics import pair_labels

        obj = self.objects[index]
        p1, o1, p2, o2 = contacts
        S, eps, _ = pair_labels(p1, o1, p2, o2, center=obj.center_of_mass, mass=obj.mass,
                                config=self.stability, radius=radius)
        angles = self.fan if first_angle is None else (float(first_angle), *self.fan)
        self.jobs.append(Job(group, kind, name, self.ids[index], index, p1, o1, p2, o2, angles,
                             radius, float(S), float(eps)))

    def add_executable(self, group: str, kind: str, index: int, mesh: trimesh.Trimesh,
                       points: np.ndarray, candidates: list[list[tuple[int, int]]],
                       radius: float) -> int:
        """Per list of ``candidates`` (``grasp_sets.validity_candidates``' ranks, or
        ``zero_candidates``' draws, over ``points`` (n, 3)), the first keypoint pair the Panda can
        execute (checked in parallel), its feasible angle tried first, as a job of ``group``;
        returns how many lists got one."""
        snapped = [[self._snap(mesh, points[i], points[j]) for i, j in ranked]
                   for ranked in candidates]
        calls = (delayed(first_feasible)(self.objects[index], [(c[0], c[2]) for c in ranked],
                                         self.fan, self.config) for ranked in snapped)
        added = 0
        for ranked, contacts, hit in zip(candidates, snapped, in_parallel(
                calls, len(candidates), f"{group} pairs", self.n_jobs)):
            if hit is not None:
                i, j = ranked[hit[0]]
                self._add_snapped(group, kind, f"{i}-{j}", index, contacts[hit[0]], radius,
                                  first_angle=hit[1])
                added += 1
        return added


def recorded_object(mesh: trimesh.Trimesh, path: Path) -> SimObject:
    """``mesh`` with the mass, centre of mass and inertia of the ``meta.json`` at ``path``; a
    record without them, or with a non-finite one, is an InputError naming it."""
    meta = load_json(path)
    check_meta(path, meta)  # mass and centre of mass
    try:
        obj = SimObject.from_record(mesh, meta)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"needs inertia (9 numbers): {exc}") from None
    if not np.all(np.isfinite(obj.inertia)):
        raise InputError(path, "inertia must be finite")
    return obj


def _add_test_object(builder: _Builder, oid: str, kind: str, paths: Paths, params: dict,
                     predictor, validity_count: int, zero_count: int) -> int:
    """Add the four grasps of object ``oid``, ``validity_count`` validity grasps and
    ``zero_count`` pairs with S = 0; returns how many validity grasps it got."""
    source = params["train"]["cloud_source"]
    seed = int(params["base"]["seed"])
    mesh = load_mesh(paths.objects / oid / "mesh.obj")
    index = builder.add_object(oid, recorded_object(mesh, paths.objects / oid / "meta.json"))
    _, points, normals = read_keypoints(paths.keypoints / oid / f"{source}.npy")
    labels = read_labels(paths.labels / oid / f"{source}.npz", len(points))
    center = builder.objects[index].center_of_mass
    radius = object_radius(points, center, None)
    if predictor is not None:
        cloud = load_npy(paths.objects / oid / f"{source}.npy").T.astype(np.float64)
        top = predictor.predict(cloud, top=1)
        if top:
            builder.add("grasp", kind, "network", index, mesh, top[0].c1, top[0].c2, radius,
                        first_angle=top[0].theta)
    a, b = (int(v) for v in labels["best_pair"])
    builder.add("grasp", kind, "analytic_best", index, mesh, points[a], points[b], radius)
    c1, c2 = grasp_sets.intuitive_pair(mesh, center)
    builder.add("grasp", kind, "intuitive", index, mesh, c1, c2, radius)
    pair = grasp_sets.random_antipodal_pair(points, normals, builder.stability.mu,
                                            rng(seed, "simulate", oid, "random"))
    if pair is not None:
        builder.add("grasp", kind, "random", index, mesh, points[pair[0]], points[pair[1]], radius)
    candidates = grasp_sets.validity_candidates(labels["S"], points, validity_count, VALIDITY_TRIES)
    added = builder.add_executable("validity", kind, index, mesh, points, candidates, radius)
    if zero_count > 0:
        zeros = grasp_sets.zero_candidates(labels["S"], points, zero_count, VALIDITY_TRIES,
                                           rng(seed, "simulate", oid, "zero"))
        builder.add_executable("zero", kind, index, mesh, points, zeros, radius)
    return added


def _contacts(job: Job, result: dict[str, Any], gripped: bool) -> tuple | None:
    """(p1, o1, p2, o2), each (3,): the planned contacts and outward normals of ``job`` or
    (``gripped``) those the pads made in ``result`` (None: the object was not held)."""
    if not gripped:
        return job.p1, job.o1, job.p2, job.o2
    if result["pad_points"] is None:
        return None
    (p1, p2), (o1, o2) = result["pad_points"], result["pad_normals"]
    return p1, o1, p2, o2


def gripped_stability(job: Job, result: dict[str, Any], obj: SimObject, stability) -> float | None:
    """The model's S at the contacts the pads made in ``result`` (the grasp the hand actually
    executed), with ``job``'s object radius; None when the object was not held."""
    from stablegrasp.mechanics import pair_labels

    contacts = _contacts(job, result, gripped=True)
    if contacts is None:
        return None
    S, _, _ = pair_labels(*contacts, center=obj.center_of_mass, mass=obj.mass, config=stability,
                          radius=job.radius)
    return float(S)


def _off_line(job: Job, obj: SimObject) -> tuple[np.ndarray, np.ndarray]:
    """The unit axis (3,) of the planned grasp line of ``job`` and the perpendicular (3,, m)
    from that line to the centre of mass of ``obj``."""
    axis = (job.p2 - job.p1) / np.linalg.norm(job.p2 - job.p1)
    offset = obj.center_of_mass - job.p1
    return axis, offset - np.dot(offset, axis) * axis


def hang_depth(job: Job, obj: SimObject) -> float:
    """How far (m) the centre of mass of ``obj`` lies below the planned grasp line of ``job``
    (negative: above it): the vertical part of the perpendicular from the line to it.

    The knock turns the object about the grasp axis; gravity turns a hanging object back and a
    standing one further, which S, a measure of the wrenches the grasp resists in its starting
    pose, does not see.
    """
    return float(-_off_line(job, obj)[1][2])


def spin_inertia(job: Job, obj: SimObject) -> float:
    """The moment of inertia (kg m^2) of ``obj`` about the planned grasp line of ``job``: about the
    parallel axis through the centre of mass plus mass times the squared distance to it.

    A knock that spins the object in the hand (``sim.FAILURES``) meets this inertia before
    the pads' torsion: S, a quasi-static measure, does not see it.
    """
    axis, perpendicular = _off_line(job, obj)
    return float(axis @ obj.inertia @ axis + obj.mass * perpendicular @ perpendicular)


def knock_capacity(job: Job, result: dict[str, Any], obj: SimObject, stability,
                   gripped: bool = False) -> float | None:
    """The model's capacity (N) against the knock of ``result``: the largest push along the
    impact's inward normal, at the impact point, that the pair resists, at the planned contacts
    of ``job`` or (``gripped``) at those the pads made (None: no impact)."""
    from stablegrasp.mechanics import wrench_capacity

    contacts = _contacts(job, result, gripped)
    if result["impact_point"] is None or contacts is None:
        return None
    force = -np.asarray(result["impact_normal"])
    moment = np.cross(np.asarray(result["impact_point"]) - obj.center_of_mass, force)
    return wrench_capacity(*contacts, np.concatenate([force, moment]), center=obj.center_of_mass,
                           mass=obj.mass, config=stability, radius=job.radius)


def validity_shares(count: int, objects: int, spread: int) -> list[int]:
    """How many of ``count`` validity grasps each of ``objects`` objects is asked for: shared out
    as evenly as possible over the first ``spread`` of them (at least one), none for the rest.
    (An object with fewer pairs than its share passes the shortfall on to the next one.)"""
    spread = max(1, min(spread, objects))
    return [count // spread + (k < count % spread) if k < spread else 0 for k in range(objects)]


def fig10_box(size: np.ndarray, density: float) -> tuple[trimesh.Trimesh, SimObject]:
    """A box of ``size`` (3,) m resting at the origin (its base centred there), as a mesh and
    as the object it simulates as, of uniform ``density`` (kg/m^3)."""
    mesh = box_mesh(size, [0.0, 0.0, size[2] / 2])
    return mesh, SimObject.from_mesh(mesh, mesh.volume * density)


def fig10_pairs(size: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Through the centroid of a box of ``size`` (3,) resting at the origin: the contacts (3,)
    across its shorter (``"short"``) and its longer (``"long"``) horizontal side."""
    center = np.array([0.0, 0.0, size[2] / 2])
    pairs = {}
    for span, axis in (("short", int(np.argmin(size[:2]))), ("long", int(np.argmax(size[:2])))):
        offset = np.zeros(3)
        offset[axis] = size[axis] / 2
        pairs[span] = (center + offset, center - offset)
    return pairs


def _rho(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Spearman's rho of ``x`` with ``y`` along their last axis (..., n): Pearson's r of their
    ranks, ties averaged, as ``scipy.stats.spearmanr`` has it; NaN where either is constant."""
    from scipy.stats import rankdata

    rx, ry = (rankdata(v, axis=-1) for v in (x, y))
    rx, ry = rx - rx.mean(-1, keepdims=True), ry - ry.mean(-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = (rx * ry).sum(-1) / np.sqrt((rx * rx).sum(-1) * (ry * ry).sum(-1))
    return np.clip(r, -1.0, 1.0)


def _by_object(x: list[float], y: list[float], objects: list[str]
               ) -> list[tuple[np.ndarray, np.ndarray]]:
    """``x`` and ``y`` (n,) cut by ``objects`` (n,), the object of each value, in the order the
    objects first appear; only objects with three values or more and neither side constant."""
    groups = []
    for oid in dict.fromkeys(objects):
        a, b = (np.array([v for v, o in zip(values, objects) if o == oid], dtype=np.float64)
                for values in (x, y))
        if len(a) >= 3 and np.ptp(a) > 0 and np.ptp(b) > 0:
            groups.append((a, b))
    return groups


def _pooled_rho(groups: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Spearman's rho of each object's (x, y) of ``groups`` (each (..., n_object)), pooled as
    the mean over the objects weighted by their grasp counts (Hunter and Schmidt's pooled
    correlation), over the objects whose rho is finite."""
    rhos = np.stack([_rho(a, b) for a, b in groups])
    sizes = np.array([a.shape[-1] for a, _ in groups], dtype=np.float64)
    weights = np.where(np.isfinite(rhos), sizes.reshape(-1, *[1] * (rhos.ndim - 1)), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.nansum(weights * rhos, axis=0) / weights.sum(axis=0)


def pooled_spearman(x: list[float], y: list[float], objects: list[str]) -> float | None:
    """Spearman's rho of ``x`` with ``y`` within each object of ``objects`` (n,), pooled over
    the objects by :func:`_pooled_rho` (S compares grasps within one object, so values of two
    objects are never ranked together; an object of few grasps counts for few); None where no
    object has three values that are not constant."""
    groups = _by_object(x, y, objects)
    return float(_pooled_rho(groups)) if groups else None


def pooled_spearman_interval(x: list[float], y: list[float], objects: list[str],
                             gen: np.random.Generator) -> list[float] | None:
    """The ``CONFIDENCE`` percentile bootstrap interval [low, high] of :func:`pooled_spearman`:
    the pairs (x, y) resampled with replacement within each object, ``BOOTSTRAP_RESAMPLES`` times
    (``scipy.stats.bootstrap``, one sample of indices per object); None where it has no value
    (too few grasps, or so few that some resample leaves every object's values constant)."""
    import warnings

    from scipy.stats import DegenerateDataWarning, bootstrap

    groups = _by_object(x, y, objects)
    if not groups:
        return None

    def statistic(*indices: np.ndarray, axis: int = -1) -> np.ndarray:
        return _pooled_rho([(a[i], b[i]) for (a, b), i in zip(groups, indices)])

    with warnings.catch_warnings():  # the degenerate resamples named above: None, not a warning
        warnings.simplefilter("ignore", RuntimeWarning)
        warnings.simplefilter("ignore", DegenerateDataWarning)
        result = bootstrap([np.arange(len(a)) for a, _ in groups], statistic, vectorized=True,
                           n_resamples=BOOTSTRAP_RESAMPLES, confidence_level=CONFIDENCE,
                           method="percentile", rng=gen)
    low, high = result.confidence_interval
    return [float(low), float(high)] if np.isfinite([low, high]).all() else None


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def summarise(jobs: list[Job], results: list[dict[str, Any]], seed: int) -> dict[str, Any]:
    """Per shape: medians of the four grasps, validity correlations (within each validity
    object, pooled over them) with the interval of S's, and counts; the bootstrap of a
    shape seeded by ``rng(seed, "simulate", kind, "bootstrap")``."""
    metrics: dict[str, Any] = {}
    for kind in KINDS:
        rows = [(j, r) for j, r in zip(jobs, results) if j.kind == kind]
        if not rows:
            continue
        entry: dict[str, Any] = {}
        for name in GRASP_NAMES:
            four = [(j, r) for j, r in rows if j.group == "grasp" and j.name == name]
            entry[name] = _median([r["critical_mass"] for _, r in four])
            entry[f"{name}_S"] = _median([j.S for j, _ in four])
        valid = [(j, r) for j, r in rows if j.group == "validity" and r["feasible"]]
        masses = [r["critical_mass"] for _, r in valid]
        objects = [j.oid for j, _ in valid]
        entry["spearman"] = pooled_spearman([j.S for j, _ in valid], masses, objects)
        entry["spearman_interval"] = pooled_spearman_interval(
            [j.S for j, _ in valid], masses, objects, rng(seed, "simulate", kind, "bootstrap"))
        entry["spearman_epsilon"] = pooled_spearman([j.epsilon for j, _ in valid], masses, objects)
        entry["spearman_literal"] = pooled_spearman([j.literal for j, _ in valid], masses, objects)
        for column, key in MEASURE_COLUMNS:
            triples = [(r[column], r["critical_mass"], j.oid) for j, r in valid
                       if r[column] is not None]
            entry[key] = pooled_spearman(*map(list, zip(*triples))) if triples else None
        entry["validity_grasps"] = sum(j.group == "validity" for j, _ in rows)
        entry["validity_feasible"] = len(valid)
        entry["validity_on_objects"] = len(set(objects))
        entry["validity_failures"] = {mode: sum(r["failure"] == mode for _, r in valid)
                                      for mode in FAILURES}
        zero = [(j, r) for j, r in rows if j.group == "zero" and r["feasible"]]
        entry["zero_grasps"] = len(zero)
        for group, pairs in (("validity", valid), ("zero", zero)):
            entry[f"{group}_held"] = (sum(r["held"] for _, r in pairs) / len(pairs)) if pairs else None
            entry[f"{group}_critical_mass"] = _median([r["critical_mass"] for _, r in pairs])
        entry["spearman_between_runs"], entry["critical_mass_sd"] = between_runs(rows)
        entry["spearman_with_zero"] = pooled_spearman([j.S for j, _ in valid + zero],
                                                      [r["critical_mass"] for _, r in valid + zero],
                                                      [j.oid for j, _ in valid + zero])
        entry["infeasible"] = sum(not r["feasible"] for _, r in rows)
        entry["not_impacted"] = sum(r["held"] and not r["impacted"] for _, r in rows)
        entry["objects"] = sorted({j.oid for j, _ in rows})
        metrics[kind] = entry
    return metrics


def _fig10_table(jobs: list[Job], results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    table = []
    for index, size, short, long in FIG10:
        row: dict[str, Any] = {"index": index, "size": list(size),
                               "paper": {"short": short, "long": long}}
        for j, r in zip(jobs, results):
            if j.group == "fig10" and j.name.startswith(f"{index}:"):
                row[j.name.split(":")[1]] = {"critical_mass": r["critical_mass"], "S": j.S,
                                             "epsilon": j.epsilon, "held": r["held"],
                                             "feasible": r["feasible"], "failure": r["failure"],
                                             "spin_inertia": r["spin_inertia"],
                                             "pad_point_counts": r["pad_point_counts"],
                                             "critical_masses": r["critical_masses"]}
        row["longer_holds_more"] = row["long"]["critical_mass"] > row["short"]["critical_mass"]
        row["S_agrees"] = (row["long"]["S"] > row["short"]["S"]) == row["longer_holds_more"]
        table.append(row)
    return table


def claims(metrics: dict[str, Any], resolution_kg: float) -> dict[str, Any]:
    """The issue's three claims checked on ``metrics`` (``summarise``'s shapes and the Fig. 10
    table), with the bisection's resolution ``resolution_kg``: the boxes where the longer span
    holds more and where S agrees; the shapes whose rho reaches ``SPEARMAN_CLAIM`` and those
    whose whole interval lies below it; the shapes where the network meets ``NETWORK_CLAIM``,
    and of the others those it would meet were its critical mass ``resolution_kg`` higher (a
    tie within what the bisection tells apart)."""
    shapes = [k for k in KINDS if k in metrics]

    def network_meets(entry: dict[str, Any], extra: float) -> bool:
        net, best, intuitive = (entry.get(n) for n in ("network", "analytic_best", "intuitive"))
        if net is None or best is None or intuitive is None:
            return False
        return net + extra >= NETWORK_CLAIM * best and net + extra > intuitive

    met = [k for k in shapes if network_meets(metrics[k], 0.0)]
    interval = {k: metrics[k].get("spearman_interval") for k in shapes}
    return {
        "resolution": resolution_kg,
        "fig10": {"boxes": len(metrics["fig10"]),
                  "longer_holds_more": sum(r["longer_holds_more"] for r in metrics["fig10"]),
                  "S_agrees": sum(r["S_agrees"] for r in metrics["fig10"])},
        "spearman": {"threshold": SPEARMAN_CLAIM,
                     "met": [k for k in shapes if metrics[k]["spearman"] is not None
                             and metrics[k]["spearman"] >= SPEARMAN_CLAIM],
                     "interval_below": [k for k in shapes
                                        if interval[k] and interval[k][1] < SPEARMAN_CLAIM]},
        "network": {"of_best": NETWORK_CLAIM, "met": met,
                    "within_resolution": [k for k in shapes if k not in met
                                          and network_meets(metrics[k], resolution_kg)]},
    }


GRASP_COLUMNS = ("group", "kind", "object", "name", "S", "epsilon", "literal", "angle", "feasible",
                 "held", "impacted", "critical_mass", "trials", "failure",
                 *(c for c, _ in MEASURE_COLUMNS), "p1", "p2", "pad1", "pad2", "pad_point_counts",
                 "critical_masses")


def _point(values) -> str:
    """A point (3,) as ``x y z`` (empty for None)."""
    return "" if values is None else " ".join(f"{v:.6g}" for v in values)


def _number(value: float | None) -> str:
    return "" if value is None else f"{value:.6g}"


def write_grasps_csv(path: Path, jobs: list[Job], results: list[dict[str, Any]]) -> None:
    """Every simulated grasp, one row each (``GRASP_COLUMNS``; the planned contacts and the
    pads' centres of pressure once held as ``x y z``; the median run's result, then every
    run's critical mass), atomically."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(GRASP_COLUMNS)
    for j, r in zip(jobs, results):
        pads = r["pad_points"] or (None, None)
        writer.writerow([j.group, j.kind, j.oid, j.name, f"{j.S:.6g}", f"{j.epsilon:.6g}",
                         _number(j.literal), _number(r["angle"]),
                         r["feasible"], r["held"], r["impacted"], f"{r['critical_mass']:.6g}",
                         r["trials"], r["failure"] or "",
                         *(_number(r[c]) for c, _ in MEASURE_COLUMNS),
                         _point(j.p1), _point(j.p2), _point(pads[0]), _point(pads[1]),
                         " ".join(map(str, r["pad_point_counts"] or ())),
                         " ".join(f"{m:.6g}" for m in r["critical_masses"])])
    with atomic_path(path, ".csv") as tmp:
        tmp.write_text(buffer.getvalue(), encoding="utf-8")


def _film_strip(builder: _Builder, jobs: list[Job], results: list[dict[str, Any]],
                config: SimConfig, path: Path) -> None:
    from stablegrasp.plots.sim import FilmStrip, film_strip

    for j, r in zip(jobs, results):
        if j.group == "fig10" and j.name == f"{FILM_BOX}:{FILM_SPAN}" and r["feasible"]:
            mass = min(r["critical_mass"] + config.tolerance, config.mass_bounds[1])
            strip = FilmStrip()
            trial = run_trial(builder.objects[j.obj], Grasp(j.p1, j.p2, r["angle"]), mass, config,
                              snapshot=strip)
            verdict = "survived" if trial.survived else f"failed ({trial.failure})"
            film_strip(strip.frames, f"Fig. 10 box {FILM_BOX}, {FILM_SPAN} span: "
                                     f"{mass:.2f} kg ball, {verdict}", path)
            return


def stage_counts(sim: dict[str, Any]) -> dict[str, int]:
    """The ``STAGE_COUNTS`` of the ``simulate`` params group; a missing or bad one is an
    InputError naming it."""
    counts = {name: sim.get(name) for name in STAGE_COUNTS}
    for name, value in counts.items():  # by the whole rule, its bounds both ways
        check_value(f"simulate.{name}", value, RULES[f"simulate.{name}"], PARAMS_NAME)
    return counts


def repeat_jitter(sim: dict[str, Any], jitter_um: float | None = None) -> float:
    """The distance (m) a repeated bisection moves each contact: ``jitter_um`` micrometres, else
    the ``simulate`` group ``sim``'s ``jitter_um`` (checked by ``params.RULES``; default
    ``JITTER_UM``). Divided by 1e6, not multiplied by 1e-6: 100 um is then 1e-4 m, not
    9.999999999999999e-05."""
    return float(sim.get("jitter_um", JITTER_UM) if jitter_um is None else jitter_um) / 1e6


def build_jobs(params: dict[str, Any], paths: Paths, config: SimConfig) -> _Builder:
    """The stage's objects and jobs, in the stage's order: per shape, each test object's four
    grasps, validity and zero pairs, then Fig. 10's boxes (see the module docstring)."""
    from stablegrasp.refinement import RefinementConfig

    counts = stage_counts(params.get("simulate") or {})
    seed = int(params["base"]["seed"])
    builder = _Builder(StabilityConfig.from_params(params["label"]),
                       tuple(float(a) for a in approach_angles(counts["approach_angles"])),
                       RefinementConfig.from_params(params).edge_tolerance, config,
                       counts["n_jobs"])
    chosen = test_objects(paths, counts["objects_per_shape"], seed)
    predictor = _load_predictor(paths, params)
    for kind in KINDS:
        ids = chosen.get(kind, [])
        spread = counts["validity_objects"]
        shares = validity_shares(counts["validity_grasps"], len(ids), spread)
        zero_shares = validity_shares(counts["zero_grasps"], len(ids), spread)
        shortfall = 0
        for oid, share, zeros in zip(ids, shares, zero_shares):
            asked = share + shortfall
            shortfall = asked - _add_test_object(builder, oid, kind, paths, params, predictor,
                                                 asked, zeros)
    density = float(params["generate"]["density"])
    for index, size, _, _ in FIG10:
        mesh, box = fig10_box(np.asarray(size), density)
        obj = builder.add_object(f"box_{index}", box)
        radius = float(np.linalg.norm(np.asarray(size)) / 2)
        for span, (c1, c2) in fig10_pairs(np.asarray(size)).items():
            builder.add("fig10", "box", f"{index}:{span}", obj, mesh, c1, c2, radius)
    return builder


def add_measures(builder: _Builder, jobs: list[Job], results: list[dict[str, Any]]
                 ) -> list[dict[str, Any]]:
    """``results`` (of ``jobs``, in order) with the ``MEASURE_COLUMNS`` filled in."""
    for j, r in zip(jobs, results):
        obj = builder.objects[j.obj]
        r["S_gripped"] = gripped_stability(j, r, obj, builder.stability)
        r["knock_capacity"] = knock_capacity(j, r, obj, builder.stability)
        r["knock_capacity_gripped"] = knock_capacity(j, r, obj, builder.stability, gripped=True)
        r["hang_depth"] = hang_depth(j, obj)
        r["spin_inertia"] = spin_inertia(j, obj)
    return results


def figures(jobs: list[Job], results: list[dict[str, Any]], seed: int, config: SimConfig,
            jitter: float) -> dict[str, Any]:
    """The stage's metrics of ``results`` (``median_results`` of ``jobs``' runs, the contacts
    moved by ``jitter`` m in all but the first): ``summarise``'s shapes, the Fig. 10 table,
    the runs and the issue's ``claims``."""
    metrics = summarise(jobs, results, seed)
    metrics["fig10"] = _fig10_table(jobs, results)
    metrics["runs"] = {"repeats": len(results[0]["critical_masses"]) if results else 0,
                       "jitter": jitter}
    metrics["claims"] = claims(metrics, resolution(config))
    return metrics


def simulate(params: dict[str, Any], paths: Paths) -> dict[str, Any]:
    """Run the stage (see the module docstring); returns the metrics written."""
    from stablegrasp.plots.sim import critical_mass_bars, stability_scatter

    sim = params.get("simulate") or {}
    counts = stage_counts(sim)
    literal = sim.get("literal_measure", False)  # a flag, and repeats a count (params.RULES)
    repeats, jitter = int(sim.get("repeats", 1)), repeat_jitter(sim)
    seed = int(params["base"]["seed"])
    config = SimConfig.from_params(params)
    builder = build_jobs(params, paths, config)
    jobs = builder.jobs
    if literal:
        jobs = literal_measures(jobs, builder.objects, builder.stability, counts["n_jobs"])
    results = median_results(repeated_runs(builder, jobs, config, counts["n_jobs"], repeats, jitter,
                                           rng(seed, "simulate", "repeats")))
    metrics = figures(jobs, results, seed, config, jitter)
    save_json(paths.metrics, metrics)
    paths.figures.mkdir(parents=True, exist_ok=True)
    write_grasps_csv(paths.figures / "grasps.csv", jobs, results)
    critical_mass_bars({k: v for k, v in metrics.items() if k in KINDS}, GRASP_NAMES,
                       paths.figures / "critical_mass.png")
    rows = []
    for label, values, key in (("S, planned contacts", [j.S for j in jobs], "spearman"),
                               ("S, contacts the pads made", [r["S_gripped"] for r in results],
                                "spearman_gripped")):
        scatter = {}
        for kind in KINDS:
            pairs = [(v, r["critical_mass"]) for j, r, v in zip(jobs, results, values)
                     if j.kind == kind and j.group == "validity" and r["feasible"] and v is not None]
            if pairs:
                scatter[kind] = tuple(np.asarray(v) for v in zip(*pairs))
        rows.append((label, scatter, {k: metrics[k][key] for k in scatter}))
    stability_scatter(rows, paths.figures / "stability_vs_mass.png")
    _film_strip(builder, jobs, results, config, paths.figures / "film_strip.png")
    return metrics
