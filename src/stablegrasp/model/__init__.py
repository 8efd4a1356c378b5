"""The learned grasp predictor: L2G (sampler, regressor, classifier) on a DeCo encoder.

Importing this package needs only torch and NumPy; the Lightning training code lives in
``module``, ``data``, ``training`` and ``pretraining`` and is imported where it is used.
"""

from stablegrasp.model.clouds import denormalise, normalise, resample
from stablegrasp.model.l2g import L2G
from stablegrasp.model.split import split_objects

__all__ = ["L2G", "denormalise", "normalise", "resample", "split_objects"]
