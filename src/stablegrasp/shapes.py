"""The six object kinds of the paper and their meshes.

KINDS is the one list of kind names; every table and figure uses this order.
"""

from __future__ import annotations

KINDS = ("sphere", "cylinder", "triangular_prism", "rectangular_prism", "octagonal_prism",
         "two_hemispheres")
