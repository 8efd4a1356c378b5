"""stablegrasp: where two fingers should hold an object so that it survives a knock.

The package follows the paper's pipeline, one idea per module:

* ``shapes``, ``sensing``, ``dataset``, ``keypoints``: the objects, their clouds and keypoints;
* ``loader``: reading users' clouds (``.npy``, ``.ply``, ``.pcd``), validated at the boundary;
* ``mechanics``: the two-contact soft-finger stability S of Eq. 1-3 (and the paper's literal method);
* ``labelling``: S for every keypoint pair of every object, in parallel;
* ``model``, ``inference``: the L2G predictor with a DeCo encoder;
* ``sim``: the critical-ball-mass experiment in pybullet;
* ``report``: the versioned report.
"""

__version__ = "0.1.0"

from stablegrasp.kernels import cap_at_avx2 as _cap_at_avx2

_cap_at_avx2()  # before NumPy or torch loads (stablegrasp.kernels)
