"""Contact frames, the grasp matrix G of Eq. 3, and the force-closure test of two soft contacts.

A finger at ``p`` with **inward** normal ``n`` applies f = a t1 + b t2 + N n and the torsional
moment M n; the wrench it exerts about the centre of mass ``c`` is
``w = [f ; (p - c) x f + M n] = G_i (a, b, N, M)``. Wrenches are in the normalised coordinates of
Eq. 1, x = (F / f_ref, M / (f_ref l)), so G here already carries that scaling.
"""

from __future__ import annotations

import math

import numpy as np

from stablegrasp.mechanics.config import VERTICAL_TOL, StabilityConfig
from stablegrasp.params import MIN_TORQUE_LENGTH


def contact_frames(inward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangents of the design page's contact frame.

    inward : (m, 3) float64 unit inward normals n.
    Returns t1, t2 : (m, 3) float64 with t1 = n x z / |n x z| (x in place of z for a vertical
    normal) and t2 = n x t1.
    """
    ref = np.broadcast_to(np.array([0.0, 0.0, 1.0]), inward.shape).copy()
    cross = np.cross(inward, ref)
    vertical = np.linalg.norm(cross, axis=1) < VERTICAL_TOL
    ref[vertical] = (1.0, 0.0, 0.0)
    t1 = np.cross(inward, ref)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(inward, t1)


def contact_wrench_matrices(points: np.ndarray, outward: np.ndarray, center: np.ndarray
                            ) -> np.ndarray:
    """Physical wrench matrices of single contacts, before normalisation.

    points : (m, 3) float64 contact points; outward : (m, 3) float64 outward unit normals;
    center : (3,) float64 centre of mass.
    Returns (m, 6, 4) float64: columns t1, t2, n (with their moments (p - c) x .) and the
    torsion column [0 ; n], acting on (a, b, N, M) in newtons and newton-metres.
    """
    inward = -outward
    t1, t2 = contact_frames(inward)
    arm = points - center
    out = np.zeros((len(points), 6, 4))
    for col, axis in enumerate((t1, t2, inward)):
        out[:, :3, col] = axis
        out[:, 3:, col] = np.cross(arm, axis)
    out[:, 3:, 3] = inward
    return out


def normalise_wrenches(wrench: np.ndarray, f_ref: float, torque_length: float) -> np.ndarray:
    """Rows of wrench matrices in Eq. 1's coordinates: forces / f_ref, moments / (f_ref l).

    wrench : (..., 6, c) float64. Returns the same shape.
    """
    scale = np.array([1.0, 1.0, 1.0, 1.0 / torque_length, 1.0 / torque_length,
                      1.0 / torque_length]) / f_ref
    return wrench * scale[:, None]


def gravity_wrench(mass: float, config: StabilityConfig) -> np.ndarray:
    """w_g of the design page in normalised coordinates: (6,) float64 (zero with gravity off)."""
    w = np.zeros(6)
    if config.gravity:
        w[2] = -mass * config.g / config.f_ref
    return w


def resolve_torque_length(config: StabilityConfig, span: float, radius: float) -> float:
    """The torque length l in metres: the configured number, the grasp span or the object radius;
    inf where that is under ``MIN_TORQUE_LENGTH``.

    Only contacts that coincide, as far as a grasp goes, give a length that short (a span under
    it with ``grasp_span``; both contacts that close to the centre with ``object_radius``). At
    one point the forces' moments are p x f of their sum, so G has rank 5 or less (4 for
    opposite normals), and S = 0 as the design page says: an infinite length gives the moments
    no scale (G's moment rows 0, :func:`normalise_wrenches`), so that this holds exactly, not
    through a division by zero or a scale that overflows."""
    if config.torque_length == "grasp_span":
        length = float(span)
    elif config.torque_length == "object_radius":
        length = float(radius)
    else:
        length = float(config.torque_length)
    return length if length >= MIN_TORQUE_LENGTH else math.inf


def force_closure(p1: np.ndarray, o1: np.ndarray, p2: np.ndarray, o2: np.ndarray, mu: float
                  ) -> np.ndarray:
    """Nguyen's antipodal test of two soft contacts, gravity off.

    p1, p2 : (..., 3) contact points; o1, o2 : (..., 3) outward normals; mu : friction.
    Returns (...) bool: n1.d > cos(atan mu) and -n2.d > cos(atan mu), n = -o, d = (p2 - p1)/|.|.
    """
    d = p2 - p1
    length = np.linalg.norm(d, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = d / length[..., None]
    cos_cone = math.cos(math.atan(mu))
    ok1 = np.sum(-o1 * d, axis=-1) > cos_cone
    ok2 = np.sum(o2 * d, axis=-1) > cos_cone
    return ok1 & ok2 & (length > 0)
