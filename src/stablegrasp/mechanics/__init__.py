"""The two-contact soft-finger stability model of Eq. 1-3 (``shared/design/stability-model.md``).

``pair_stability`` and ``object_stability`` compute S exactly (to the tolerances of
:mod:`~stablegrasp.mechanics.config`) and fast; ``literal_pair_stability`` is the paper's own
sampled-hull method, kept as the speed and ranking baseline; ``object_labels`` returns S with
Ferrari-Canny epsilon and the force-closure flags that share its work; ``wrench_capacity`` is
one ray of the domain: how large a given disturbance the pair resists.
"""

from stablegrasp.mechanics.config import StabilityConfig
from stablegrasp.mechanics.contact import force_closure
from stablegrasp.mechanics.directions import direction_set
from stablegrasp.mechanics.literal import literal_pair_stability
from stablegrasp.mechanics.stability import (ObjectLabels, object_labels, object_radius,
                                             object_stability, pair_labels, pair_stability,
                                             pairs_stability, wrench_capacity)

__all__ = ["StabilityConfig", "ObjectLabels", "pair_stability", "pairs_stability", "pair_labels",
           "object_stability", "object_labels", "literal_pair_stability", "force_closure",
           "direction_set", "wrench_capacity", "object_radius"]
