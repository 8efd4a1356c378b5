"""The CPU kernels the pipeline's numerics run on: capped at AVX2, so that machines with and
without AVX-512 give the same bytes (README, "Reproducibility across machines").

NumPy, OpenBLAS, PyTorch's ATen and oneDNN each choose their kernels by the CPU, and their
AVX-512 kernels round and sum otherwise than their AVX2 ones: on an AMD EPYC with AVX-512
(Zen 4), `generate` wrote the cameras' poses of 562 of the 600 objects and 46 stitched normals
files with other last bits than on an AVX2 EPYC, and the labels differed in their last bits,
until NumPy's AVX-512 kernels and OpenBLAS's SkylakeX ones were turned off. Each library reads
its variable once, when it loads, so :func:`cap_at_avx2` must run before NumPy or torch is
imported: the package's ``__init__`` calls it. A value the caller set is kept. On a CPU without
AVX-512 the values name what the libraries choose by themselves. (MKL's reproducible mode is
pretraining's alone: ``model.pretraining.reproducible_mkl``.)
"""

from __future__ import annotations

import os

#: Environment variable -> value: the AVX-512 kernels off, the AVX2 ones on.
AVX2_KERNELS = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",  # NumPy's dispatch targets
    "OPENBLAS_CORETYPE": "Zen",  # OpenBLAS's AVX2 (Haswell) kernels
    "ATEN_CPU_CAPABILITY": "avx2",  # PyTorch's own kernels
    "ONEDNN_MAX_CPU_ISA": "AVX2",  # PyTorch's oneDNN kernels
}


def cap_at_avx2() -> None:
    """Set each variable of :data:`AVX2_KERNELS` that is not set yet."""
    for name, value in AVX2_KERNELS.items():
        os.environ.setdefault(name, value)


def in_force() -> dict[str, str | None]:
    """The value of each variable of :data:`AVX2_KERNELS` now (None where unset): part of what
    a result computed in this process depends on."""
    return {name: os.environ.get(name) for name in AVX2_KERNELS}
