"""The package caps NumPy's, OpenBLAS's and PyTorch's CPU kernels at AVX2 when it is imported
first (as every stage and the command line import it), and keeps a value the caller set."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from stablegrasp.kernels import AVX2_KERNELS

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"

PROBE = """
import json, os
import stablegrasp
import numpy, threadpoolctl, torch
from numpy._core._multiarray_umath import __cpu_features__
print(json.dumps({
    "env": {name: os.environ.get(name) for name in stablegrasp.kernels.AVX2_KERNELS},
    "numpy_avx512": __cpu_features__["AVX512_SKX"],
    "openblas": [i["architecture"] for i in threadpoolctl.threadpool_info()
                 if i["internal_api"] == "openblas"],
    "torch": torch.backends.cpu.get_cpu_capability(),
}))
"""


def probe(**env: str) -> dict:
    clean = {k: v for k, v in os.environ.items() if k not in AVX2_KERNELS}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**clean, **env}, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.splitlines()[-1])


def test_importing_the_package_first_caps_the_kernels_at_avx2():
    seen = probe()
    assert seen["env"] == AVX2_KERNELS
    assert seen["numpy_avx512"] is False  # off even where the CPU has AVX-512
    assert seen["openblas"] and all(arch == "Haswell" for arch in seen["openblas"])
    assert seen["torch"] in ("AVX2", "DEFAULT")  # DEFAULT: a CPU without AVX2


def test_a_value_the_caller_set_is_kept():
    seen = probe(ATEN_CPU_CAPABILITY="default", OPENBLAS_CORETYPE="Prescott")
    assert seen["env"]["ATEN_CPU_CAPABILITY"] == "default" and seen["torch"] == "DEFAULT"
    assert seen["env"]["OPENBLAS_CORETYPE"] == "Prescott"
    assert seen["env"]["NPY_DISABLE_CPU_FEATURES"] == AVX2_KERNELS["NPY_DISABLE_CPU_FEATURES"]


NUMERIC = {"numpy", "torch", "scipy", "trimesh", "open3d", "pybullet", "joblib", "numba"}


def first_imports(path: Path) -> list[str]:
    """The top-level packages ``path`` imports at module level, in order."""
    roots = []
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Import):
            roots += [a.name.split(".")[0] for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.append(node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("script", sorted(p.name for p in BENCHMARKS.glob("*.py")))
def test_every_benchmark_imports_the_package_before_numerics(script):
    """A benchmark run by itself runs under the stages' kernels, as under `make bench`."""
    roots = first_imports(BENCHMARKS / script)
    numeric = [k for k, r in enumerate(roots) if r in NUMERIC]
    assert not numeric or "stablegrasp" in roots[:numeric[0]], \
        f"benchmarks/{script} imports {roots[numeric[0]]} before stablegrasp"
