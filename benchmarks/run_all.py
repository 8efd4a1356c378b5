"""Run every benchmark of this folder in turn (``make bench``); each prints its own ratios."""

import subprocess
import sys
from pathlib import Path

BENCHMARKS = ("bench_generate.py", "bench_stability.py", "bench_general_path.py",
              "bench_inference.py", "bench_sim.py", "bench_cloud_checks.py", "probe_torsion.py",
              "probe_fig10.py", "repeat_pretrain.py")

if __name__ == "__main__":
    here = Path(__file__).resolve().parent
    failed = [name for name in BENCHMARKS
              if subprocess.run([sys.executable, str(here / name)], check=False).returncode]
    if failed:
        sys.exit(f"benchmarks failed: {', '.join(failed)}")
