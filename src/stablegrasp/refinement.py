"""The physics check of the network's candidates: analytic S on the cloud, then a local search.

The network proposes M candidates (c1 on the cloud, c2 regressed, an angle, a score) in one
forward pass; its classifier's score ranks them, but a score is not the stability S. With
``predict.refine`` on, :class:`stablegrasp.inference.Predictor` checks them with the model of
:mod:`stablegrasp.mechanics`, on nothing but the cloud (what a user has):

* the centre of mass and mass are the cloud's convex hull's (its volume centroid; its volume
  times ``generate.density``), as ``stablegrasp label`` takes them, and the object radius of the
  torque length is the largest distance of a cloud point from that centre;
* each point's fitted normal is the normal of the plane fitted (PCA) to its
  ``normal_neighbours`` nearest cloud points, turned away from the centre of mass; a contact's
  normal is the pad rule of :func:`stablegrasp.surface.contact_normal` over the fitted normals
  within ``edge_tolerance`` (on a convex edge, the direction of its normal cone nearest the
  grasp axis), the same rule the evaluation applies on the mesh;
* pairs wider than ``max_width`` (what the hand can close on) are never kept, whatever their S;
* the pairs are closed along lines, as two pads closing along a line meet the object: on each
  side the pad's first touch is the cloud point within ``ray_radius`` of the line farthest out
  along it; pressed ``pad_depth`` in, it touches the patch of points within that depth, and the
  contact is the patch's point nearest its centre (on a convex surface, where the line leaves
  the cloud; on a vertex, the vertex; a line that grazes a face closes on the face's boundary,
  a rim or an edge). The lines: through each c1 and the cloud point nearest its regressed c2;
  (``antipodes``) through each c1 along its normal, and a c1 on an edge also along the edge's
  other side; and ``centroid_lines`` horizontal lines through the centre of mass, evenly spread
  in azimuth (the intuitive grasps of the paper, which the fingers can close on from above;
  with ``network_candidates`` off, these alone). Each pair found then closes once more along
  its own axis, the line its two fingers close on;
* the ``check_pairs`` most nearly antipodal of the network's pairs (the larger of the two
  angles between a contact normal and the grasp axis, a cheap filter) and every centroid pair
  get S on the first ``coarse_directions`` directions of the set (a prefix estimate:
  :mod:`stablegrasp.mechanics.stability` measures its error);
* the ``search_pairs`` best then climb: each step moves one contact at a time to each of its
  ``search_moves`` cloud points nearest to a step of ``search_step`` metres along the surface's
  tangent directions, and keeps the best pair, for at most ``search_steps`` steps;
* the best pairs are scored on the first ``final_directions`` directions (at most
  ``label.n_directions``), best first, until the ``final_pairs`` leading ones all are.

The grasps come back ordered by S, best first; the network's score breaks ties and orders the
pairs with S = 0 after those that hold, and the pairs the filter left unchecked (S = NaN) come
last in the network's order. A pair keeps the approach angle of the candidate it came from (a
centroid pair, that of the network's best-scored candidate). The cost is the network's forward
pass plus some tens of pair evaluations (``benchmarks/bench_inference.py`` times both).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from stablegrasp.errors import InputError
from stablegrasp.grasp import DEGENERATE
from stablegrasp.mechanics import StabilityConfig, object_radius, pairs_stability
from stablegrasp.params import PARAMS_NAME
from stablegrasp.surface import contact_normal, edge_normals


@dataclass(frozen=True)
class RefinementConfig:
    """The ``predict`` params group (module docstring; the defaults are those of
    ``params.yaml``), with the physics of ``label``.

    refine : check and re-rank the network's candidates (False: the network's own order).
    network_candidates : close lines through the network's candidates (False: the centroid lines
        alone, which shows what the network adds; the evaluation measures both).
    max_width : m, the widest pair kept (wider, the hand cannot close on it).
    density : kg/m^3, the mass from the hull's volume (``generate.density``).
    """

    refine: bool = True
    network_candidates: bool = True
    edge_tolerance: float = 0.002
    antipodes: bool = True
    centroid_lines: int = 12
    ray_radius: float = 0.004
    pad_depth: float = 0.001
    check_pairs: int = 12
    coarse_directions: int = 24
    normal_neighbours: int = 20
    search_pairs: int = 1
    search_steps: int = 2
    search_step: float = 0.003
    search_moves: int = 6
    final_pairs: int = 3
    final_directions: int = 256
    max_width: float = 0.076
    density: float = 700.0
    stability: StabilityConfig = StabilityConfig()

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "RefinementConfig":
        """From the whole params dict: ``predict``, ``label`` and ``generate.density``."""
        group = dict(params.get("predict") or {})
        known = {f.name for f in dataclasses.fields(cls)} - {"density", "stability"}
        unknown = set(group) - known
        if unknown:
            raise InputError(PARAMS_NAME, f"unknown predict keys: {sorted(unknown)}")
        density = float((params.get("generate") or {}).get("density", cls.density))
        return cls(**group, density=density,
                   stability=StabilityConfig.from_params(params.get("label") or {}))


@dataclass(frozen=True)
class CheckedPair:
    """One pair of cloud points ``i``, ``j`` with its S, from candidate ``origin``; ``exact``: S
    on the ``final_directions`` (else on the coarse prefix)."""

    i: int
    j: int
    S: float
    origin: int
    exact: bool = False


class CloudPhysics:
    """What the check needs of one cloud ``points`` ``(n, 3)``: its k-d tree, hull mass
    properties, normals on demand and S of pairs of its points (both cached)."""

    def __init__(self, points: np.ndarray, config: RefinementConfig):
        from stablegrasp.labelling import hull_mass_properties

        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.config = config
        self.tree = cKDTree(self.points)
        self.center, self.mass = hull_mass_properties(self.points, config.density, None)
        self.radius = object_radius(self.points, self.center, None)
        self._normals = np.zeros_like(self.points)
        self._fitted = np.zeros(len(self.points), dtype=bool)
        self._sharp: dict[int, np.ndarray] = {}
        self._scores: dict[tuple[int, int, int], float] = {}

    def normals(self, indices) -> np.ndarray:
        """Outward unit normals ``(k, 3)`` at points ``indices``: each point's plane fit to its
        ``normal_neighbours`` nearest points, turned away from the centre of mass (fitted once,
        when first asked for)."""
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        todo = np.unique(indices[~self._fitted[indices]])
        if len(todo):
            k = min(self.config.normal_neighbours, len(self.points))
            _, near = self.tree.query(self.points[todo], k=k)
            patch = self.points[np.asarray(near).reshape(len(todo), -1)]
            patch = patch - patch.mean(axis=1, keepdims=True)
            fitted = np.linalg.eigh(np.einsum("kni,knj->kij", patch, patch))[1][:, :, 0]
            inward = np.einsum("ki,ki->k", fitted, self.points[todo] - self.center) < 0
            fitted[inward] *= -1.0
            self._normals[todo] = fitted
            self._fitted[todo] = True
        return self._normals[indices]

    def _sharp_normals(self, indices: np.ndarray) -> list[np.ndarray]:
        """For each point of ``indices``, the :func:`~stablegrasp.surface.edge_normals` among the
        fitted normals within ``edge_tolerance`` of it (``(e, 3)``, often empty); cached."""
        todo = [int(i) for i in np.unique(indices) if int(i) not in self._sharp]
        if todo:
            balls = [np.asarray(b, dtype=np.int64) for b in
                     self.tree.query_ball_point(self.points[todo], self.config.edge_tolerance)]
            self.normals(np.unique(np.concatenate(balls)))
            for i, ball in zip(todo, balls):
                self._sharp[i] = edge_normals(self._normals[i], self._normals[ball],
                                              self.points[ball] - self.points[i])
        return [self._sharp[int(i)] for i in indices]

    def contact_normals(self, pairs) -> np.ndarray:
        """``(m, 2, 3)``: the contact normals of each pair ``(i, j)`` by the pad rule of
        :func:`stablegrasp.surface.contact_normal`, over the fitted normals within
        ``edge_tolerance`` of each contact."""
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        out = self.normals(pairs).reshape(-1, 2, 3)
        sharp = self._sharp_normals(pairs.reshape(-1))
        for flat in (k for k, normals in enumerate(sharp) if len(normals)):
            k, side = divmod(flat, 2)
            axis = self.points[pairs[k, side]] - self.points[pairs[k, 1 - side]]
            axis /= max(np.linalg.norm(axis), DEGENERATE)
            out[k, side] = contact_normal(out[k, side], sharp[flat], axis)
        return out

    def stability(self, pairs, directions: int) -> np.ndarray:
        """S ``(m,)`` of the pairs ``(i, j)`` of points on the first ``directions`` of the set,
        with their :meth:`contact_normals` (0 for coincident points)."""
        keys = [(min(int(i), int(j)), max(int(i), int(j)), int(directions)) for i, j in pairs]
        todo = sorted({k for k in keys if k not in self._scores})
        if todo:
            todo_pairs = np.array([k[:2] for k in todo])
            apart = np.linalg.norm(self.points[todo_pairs[:, 0]] - self.points[todo_pairs[:, 1]],
                                   axis=1) > DEGENERATE
            S = np.zeros(len(todo))
            if apart.any():
                chosen = todo_pairs[apart]
                S[apart] = pairs_stability(self.points[chosen].reshape(-1, 3),
                                           self.contact_normals(chosen).reshape(-1, 3),
                                           np.arange(2 * len(chosen)).reshape(-1, 2),
                                           center=self.center, mass=self.mass,
                                           config=self.config.stability, count=directions,
                                           radius=self.radius)
            self._scores.update(zip(todo, S.tolist()))
        return np.array([self._scores[k] for k in keys], dtype=np.float64)

    def close(self, through: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """``(k, 2)`` int: the pair each line closes on, for lines through ``through`` ``(k, 3)``
        along ``directions`` ``(k, 3)`` (unit). On each side a pad moving along the line first
        touches the cloud point within ``ray_radius`` of the line that lies farthest out; pressed
        ``pad_depth`` in, it touches the patch of those points within that depth of the first,
        and the contact is the patch's point nearest the patch's centre (first the far end along
        the direction, then the one against it). On a face square to the line that is the point
        on the line, on a vertex the vertex. Both ends are the same point where the line touches
        the cloud at one point only, and ``-1`` where no cloud point is within reach."""
        through = np.ascontiguousarray(through, dtype=np.float64).reshape(-1, 3)
        directions = np.ascontiguousarray(directions, dtype=np.float64).reshape(-1, 3)
        return _close_lines(self.points, through, directions, float(self.config.ray_radius),
                            float(self.config.pad_depth))

    def settle(self, pairs) -> np.ndarray:
        """``(m, 2)`` the pairs ``(i, j)`` closed along their own axes (:meth:`close` on the line
        through them): where two pads closing along the grasp axis meet the cloud. Rows with a
        negative index, or with ``i == j``, come back as they are."""
        pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        axis = self.points[pairs[:, 0]] - self.points[pairs[:, 1]]
        length = np.linalg.norm(axis, axis=1)
        move = (pairs >= 0).all(axis=1) & (length > DEGENERATE)
        if move.any():
            pairs[move] = self.close(self.points[pairs[move, 1]], axis[move] / length[move, None])
        return pairs

    def edge_rays(self, indices) -> tuple[np.ndarray, np.ndarray]:
        """The points of ``indices`` on an edge and, for each, its edge normal farthest from its
        own normal: ``(e,)`` int and ``(e, 3)``, the other side of the edge to push through."""
        indices = np.asarray(indices, dtype=np.int64)
        sharp = self._sharp_normals(indices)
        on_edge = [k for k, normals in enumerate(sharp) if len(normals)]
        own = self.normals(indices[on_edge])
        far = [sharp[k][int(np.argmin(sharp[k] @ n))] for k, n in zip(on_edge, own)]
        return indices[on_edge], np.array(far).reshape(-1, 3)

    def closable(self, i: int, j: int) -> bool:
        """Whether points ``i`` and ``j`` are a pair the hand can close on: apart, and at most
        ``max_width`` apart."""
        return bool(DEGENERATE < np.linalg.norm(self.points[i] - self.points[j])
                    <= self.config.max_width)

    def misalignment(self, pairs) -> np.ndarray:
        """``(m,)`` radians: for each pair ``(i, j)``, the larger angle between a contact's normal
        (:meth:`contact_normals`) and the outward grasp axis there (0 for an antipodal pair)."""
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        axis = self.points[pairs[:, 0]] - self.points[pairs[:, 1]]
        axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), DEGENERATE)
        normals = self.contact_normals(pairs)
        cos_i = np.einsum("ki,ki->k", normals[:, 0], axis)
        cos_j = -np.einsum("ki,ki->k", normals[:, 1], axis)
        return np.arccos(np.clip(np.minimum(cos_i, cos_j), -1.0, 1.0))

    def moves(self, index: int) -> np.ndarray:
        """Cloud points one ``search_step`` away from point ``index`` along its tangent plane,
        in ``search_moves`` evenly spread directions (indices, without ``index``)."""
        normal = self.normals([index])[0]
        helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
        u = np.cross(normal, helper)
        u /= np.linalg.norm(u)
        v = np.cross(normal, u)
        angles = 2 * np.pi * np.arange(self.config.search_moves) / self.config.search_moves
        targets = self.points[index] + self.config.search_step * (
            np.outer(np.cos(angles), u) + np.outer(np.sin(angles), v))
        _, near = self.tree.query(targets)
        near = np.unique(np.atleast_1d(near))
        return near[near != index]


@njit(cache=True, fastmath=False, error_model="numpy")
def _close_lines(points, through, directions, ray_radius, pad_depth):
    """:meth:`CloudPhysics.close`'s pairs ``(k, 2)`` for ``points`` ``(n, 3)`` and the lines
    through ``through`` ``(k, 3)`` along unit ``directions`` ``(k, 3)``; ties go to the lower
    point index."""
    n, k = points.shape[0], through.shape[0]
    pairs = np.full((k, 2), -1, dtype=np.int64)
    reach = np.empty(n, dtype=np.int64)
    along = np.empty(n)
    limit = ray_radius * ray_radius
    for line in range(k):
        t, d = through[line], directions[line]
        count = 0
        for q in range(n):
            x, y, z = points[q, 0] - t[0], points[q, 1] - t[1], points[q, 2] - t[2]
            a = x * d[0] + y * d[1] + z * d[2]
            if x * x + y * y + z * z - a * a <= limit:
                reach[count] = q
                along[count] = a
                count += 1
        if count == 0:
            continue
        for side in range(2):
            sign = 1.0 if side == 0 else -1.0
            deepest = -np.inf
            for r in range(count):
                deepest = max(deepest, sign * along[r])
            cx = cy = cz = 0.0
            members = 0
            for r in range(count):
                if sign * along[r] >= deepest - pad_depth:
                    q = reach[r]
                    cx += points[q, 0]
                    cy += points[q, 1]
                    cz += points[q, 2]
                    members += 1
            cx, cy, cz = cx / members, cy / members, cz / members
            best, gap = -1, np.inf
            for r in range(count):
                if sign * along[r] >= deepest - pad_depth:
                    q = reach[r]
                    g = (points[q, 0] - cx) ** 2 + (points[q, 1] - cy) ** 2 + (points[q, 2] - cz) ** 2
                    if g < gap:
                        best, gap = q, g
            pairs[line, side] = best
    return pairs


def _climb(physics: CloudPhysics, pair: CheckedPair) -> CheckedPair:
    """Hill-climb ``pair`` by one-contact moves (module docstring) on the coarse directions."""
    best = pair
    for _ in range(physics.config.search_steps):
        moves = ([(m, best.j) for m in physics.moves(best.i)]
                 + [(best.i, m) for m in physics.moves(best.j)])
        trials = [(i, j) for i, j in moves if physics.closable(i, j)]
        if not trials:
            break
        S = physics.stability(trials, physics.config.coarse_directions)
        k = int(np.argmax(S))
        if S[k] <= best.S:
            break
        best = CheckedPair(trials[k][0], trials[k][1], float(S[k]), pair.origin)
    return best


def check_candidates(points: np.ndarray, first: np.ndarray, second: np.ndarray,
                     scores: np.ndarray, config: RefinementConfig) -> list[CheckedPair]:
    """The candidates checked and searched, best first.

    points : (n, 3) float64, the cloud the network saw (metres); first : (m,) int, c1's index
    into it; second : (m, 3) the regressed c2; scores : (m,) the network's scores.
    Returns the checked pairs (and those the search found) ordered by S and then by network
    score, the ``final_pairs`` first with S on the final directions (``exact``), the rest with
    the coarse prefix's estimate; then the unchecked pairs, S = NaN, in the network's order.
    """
    physics = CloudPhysics(points, config)
    order = np.argsort(-np.asarray(scores), kind="stable")
    rank = {int(k): r for r, k in enumerate(order)}
    first = np.asarray(first, dtype=np.int64)
    _, nearest = physics.tree.query(np.asarray(second, dtype=np.float64))
    candidates = np.arange(len(first))
    # Lines (through, direction, origin candidate, checked whatever the filter says).
    lines = []
    if config.network_candidates:
        lines.append((points[first], points[first] - points[nearest], candidates, False))
    if config.network_candidates and config.antipodes:
        lines.append((points[first], physics.normals(first), candidates, False))
        candidate_of = {int(i): k for k, i in reversed(list(enumerate(first)))}
        on_edge, far = physics.edge_rays(first)
        lines.append((points[on_edge], far, np.array([candidate_of[int(i)] for i in on_edge],
                                                     dtype=np.int64), False))
    if config.centroid_lines > 0:
        azimuth = np.pi * np.arange(config.centroid_lines) / config.centroid_lines
        level = np.column_stack([np.cos(azimuth), np.sin(azimuth), np.zeros_like(azimuth)])
        lines.append((np.tile(physics.center, (len(level), 1)), level,
                      np.full(len(level), order[0]), True))
    if not lines:
        return []
    # Every line closed at once, then each pair once more along its own axis.
    direction = np.concatenate([d for _, d, _, _ in lines])
    length = np.linalg.norm(direction, axis=1)
    valid = length > DEGENERATE
    closed = np.full((len(direction), 2), -1, dtype=np.int64)
    closed[valid] = physics.settle(physics.close(
        np.concatenate([t for t, _, _, _ in lines])[valid], direction[valid] / length[valid, None]))
    group = np.repeat(np.arange(len(lines)), [len(d) for _, d, _, _ in lines])
    seen: dict[tuple[int, int], CheckedPair] = {}
    always: set[tuple[int, int]] = set()
    for g, (_, _, origin, forced) in enumerate(lines):
        mine = closed[group == g]
        for i, j, k in sorted(zip(mine[:, 0].tolist(), mine[:, 1].tolist(), origin.tolist()),
                              key=lambda t: rank[t[2]]):
            key = (min(i, j), max(i, j))
            if i < 0 or not physics.closable(i, j):
                continue
            seen.setdefault(key, CheckedPair(i, j, float("nan"), int(k)))
            if forced:
                always.add(key)
    pairs = list(seen.values())
    if not pairs:
        return []
    # The cheap filter: the most nearly antipodal pairs are checked (stable: network order breaks
    # ties), and the centroid pairs all are.
    checked = np.argsort(physics.misalignment([(p.i, p.j) for p in pairs]), kind="stable")
    forced = np.array([k for k, key in enumerate(seen) if key in always], dtype=np.int64)
    checked = np.union1d(checked[:config.check_pairs], forced)
    S = physics.stability([(pairs[k].i, pairs[k].j) for k in checked], config.coarse_directions)
    for k, value in zip(checked, S):
        pairs[k] = dataclasses.replace(pairs[k], S=float(value))
    leaders = sorted((p for p in pairs if p.S > 0), key=lambda p: (-p.S, rank[p.origin]))
    for pair in leaders[:config.search_pairs]:
        found = _climb(physics, pair)
        key = (min(found.i, found.j), max(found.i, found.j))
        if key not in seen:
            seen[key] = found
            pairs.append(found)
    full = min(config.final_directions, config.stability.n_directions)

    def by_stability(p: CheckedPair):
        return (not np.isfinite(p.S), -p.S if np.isfinite(p.S) else 0.0, rank[p.origin])

    while True:  # score the leaders on the final directions until the final_pairs best all are
        pairs.sort(key=by_stability)
        coarse_leaders = [k for k, p in enumerate(pairs[:config.final_pairs]) if p.S > 0 and not p.exact]
        if not coarse_leaders:
            return pairs
        S = physics.stability([(pairs[k].i, pairs[k].j) for k in coarse_leaders], full)
        for k, value in zip(coarse_leaders, S):
            pairs[k] = dataclasses.replace(pairs[k], S=float(value), exact=True)
