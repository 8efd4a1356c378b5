"""The parameters of the stability model and every numerical tolerance of ``stablegrasp.mechanics``.

:class:`StabilityConfig` holds the physical parameters of Eq. 1-3 with the defaults of
``shared/design/stability-model.md`` (the ``label`` group of ``params.yaml`` fills it). The module
constants below are the one place where the package's tolerances and precision knobs live.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

from stablegrasp.params import checked_field

#: A grasp matrix whose smallest singular value is below this fraction of its largest has rank 5
#: or less: the domain D is flat and S = 0 exactly.
RANK_RTOL = 1e-9
#: A normal shorter than this is no direction (bad input).
MIN_NORMAL_NORM = 1e-12
#: The general-alpha path (torsion.py): clarabel's gap and feasibility tolerances, and its
#: gate's margin: the origin is inside D where sigma* > CONE_GATE_TOL (clarabel ends a boundary
#: pair's gate up to about 1e-8 off 0 at the defaults).
CONE_TOL = 1e-8
CONE_GATE_TOL = 1e-6
#: A contact normal closer than this to vertical (|n x z| below it) takes x in place of z for its
#: tangent frame.
VERTICAL_TOL = 1e-9
#: The origin is in D when the gate's phase-I programme finds a margin below minus this (in
#: normalised normal force, N / n_max); within +-GATE_TOL the origin is on the boundary.
GATE_TOL = 1e-9
#: Where the origin is on the boundary of D (|sigma*| <= GATE_TOL), rays start from this
#: fraction of the way to an interior point (moves rho by about as much; epsilon is 0 there).
BOUNDARY_SHIFT = 1e-6
#: Radial function: the barrier method stops when its duality bound nu / tau is below
#: max(RHO_RTOL * t, RHO_ATOL) (normalised wrench units; rho is typically 0.1-10, and a ray of
#: length 1e-6 adds about 1e-42 to S).
RHO_RTOL = 1e-6
RHO_ATOL = 1e-6
#: Newton iterations stop when the Newton decrement squared is below NEWTON_TOL (final
#: centring, and the gate) or LOOSE_TOL (intermediate centrings of the long-step method).
NEWTON_TOL = 1e-10
LOOSE_TOL = 2.0
#: At most MAX_NEWTON Newton steps per centring.
MAX_NEWTON = 200
#: The barrier parameter starts at TAU_START and grows by BARRIER_GROWTH between centrings.
TAU_START = 1.0
BARRIER_GROWTH = 60.0
#: Coarse-to-fine traversal of object_stability: (directions, fraction). Every holding pair gets
#: the first directions of the set; at each next level, the pairs whose S so far is at least
#: `fraction` of the object's best get the directions up to the level's count (a prefix of the
#: set, so earlier work is reused). The last level is the whole set (config.n_directions) and
#: also takes the REFINE_MIN_PAIRS best pairs. Labels threshold S / S_max at 0.9 and 0.5; the
#: estimates' errors (measured and reported by the label stage) are far inside the margins.
REFINE_LEVELS = ((128, 0.0), (512, 0.4), (None, 0.7))
REFINE_MIN_PAIRS = 10
#: Local refinement of Ferrari-Canny epsilon: pattern-search steps on the unit sphere, from the
#: direction of the smallest rho and the EPSILON_STARTS directions of smallest support value
#: among the first EPSILON_SCAN_DIRECTIONS of the set;
#: the oblique moves are seeded by EPSILON_PATTERN_SEED; the step stops halving at
#: EPSILON_MIN_STEP (radians, about).
EPSILON_SEARCH_STEPS = 200
EPSILON_STARTS = 1
EPSILON_SCAN_DIRECTIONS = 256
EPSILON_MIN_STEP = 1e-7
EPSILON_PATTERN_SEED = 5
#: Seed of the fixed (scrambled Sobol) direction set: part of the estimator's definition.
DIRECTION_SEED = 20240611
#: The paper's literal method: the seed of its sampled force combinations.
LITERAL_SEED = 7


@dataclasses.dataclass(frozen=True)
class StabilityConfig:
    """Physical parameters of the soft-finger model (design page, "Defaults and ablations").

    mu : friction coefficient; torsion_k, torsion_alpha : k and alpha of Eq. 2
    (a^2 + b^2 + k |M|^alpha <= mu^2 N^2); n_max : largest normal force per finger (N);
    f_ref : disturbance scale (N); torque_length : metres, ``"object_radius"`` or
    ``"grasp_span"``; gravity : hold the object's weight (D = E - w_g) or not (D = E);
    g : m/s^2; n_directions : size of the fixed direction set that estimates Eq. 1.
    """

    mu: float = 0.5
    torsion_k: float = 1.0e4
    torsion_alpha: float = 2.0
    n_max: float = 20.0
    f_ref: float = 5.0
    torque_length: float | str = "object_radius"
    gravity: bool = True
    g: float = 9.81
    n_directions: int = 2000

    def __post_init__(self) -> None:
        """Every field checked by its rule ``label.<field>`` and held as
        ``params.checked_field`` gives it (a bad one is one line naming params.yaml)."""
        for field in dataclasses.fields(self):
            object.__setattr__(self, field.name, checked_field(f"label.{field.name}",
                                                               getattr(self, field.name)))

    @classmethod
    def from_params(cls, group: Mapping[str, Any]) -> "StabilityConfig":
        """The config from the ``label`` params group (keys that are not fields are ignored)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in group.items() if k in names})

    def as_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (for fingerprints and JSON)."""
        return dataclasses.asdict(self)
