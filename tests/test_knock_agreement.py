"""benchmarks/knock_agreement.py: several simulate runs' grasps.csv compared grasp by grasp."""

from __future__ import annotations

import csv

import pytest
from scipy.stats import spearmanr

from helpers_scripts import load_script
from stablegrasp.errors import InputError


@pytest.fixture(scope="module")
def tool():
    return load_script("benchmarks/knock_agreement.py", "knock_agreement")


S = [10.0 * k for k in range(1, 13)]
A = [0.1, 0.3, 0.2, 0.5, 0.4, 0.6, 0.8, 0.7, 0.9, 1.2, 1.0, 1.1]
B = [0.2, 0.1, 0.4, 0.3, 2.0, 0.5, 0.6, 0.9, 0.7, 0.8, 1.2, 1.0]


def rows(masses, reached=None, kind="sphere"):
    """Validity grasps of one object with these critical masses (``reached[i]`` False: held
    but the ball never reached it), and a Fig. 10 row that no correlation may use."""
    reached = reached or [True] * len(masses)
    out = [{"group": "validity", "kind": kind, "object": f"{kind}_001", "name": "", "S": str(s),
            "p1": f"{k} 0 0", "p2": f"-{k} 0 0", "feasible": "True", "held": "True",
            "impacted": str(hit), "critical_mass": str(m)}
           for k, (s, m, hit) in enumerate(zip(S, masses, reached))]
    out.append({**out[0], "group": "fig10", "S": "1000", "critical_mass": "0.0"})
    return out


def test_agreement_is_the_stages_rho_within_objects(tool):
    reached = [k != 4 for k in range(12)]
    result = tool.agreement({"a": rows(A), "b": rows(B, reached)}, seed=3)
    sphere = result["sphere"]
    assert list(result) == ["sphere"]
    assert sphere["S"]["a"] == pytest.approx(spearmanr(S, A)[0])
    assert sphere["S"]["b"] == pytest.approx(spearmanr(S, B)[0])
    [pair] = sphere["between"]
    # The grasp the ball never reached in b (credited 2 kg) is left out of the comparison only.
    assert pair["runs"] == ["a", "b"] and pair["grasps"] == 11
    assert pair["rho"] == pytest.approx(spearmanr(A[:4] + A[5:], B[:4] + B[5:])[0])
    low, high = pair["interval"]
    assert -1 <= low <= pair["rho"] <= high <= 1
    assert tool.agreement({"a": rows(A), "b": rows(B, reached)}, seed=3) == result  # seeded
    assert sphere["S_mean"] == pytest.approx(spearmanr(S, [(x + y) / 2 for x, y in zip(A, B)])[0])


def test_runs_of_other_grasps_are_refused(tool):
    a, other = rows(A), rows(A)
    other[2]["p1"] = "9 9 9"
    with pytest.raises(InputError, match="^b: holds other grasps than a"):
        tool.agreement({"a": a, "b": other}, seed=3)
    with pytest.raises(InputError, match="^b: holds other grasps than a"):
        tool.agreement({"a": a, "b": a[:-1]}, seed=3)


def test_runs_are_read_from_files_and_refused_when_not_the_stages(tool, tmp_path):
    good = tmp_path / "grasps.csv"
    with open(good, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows(A)[0]))
        writer.writeheader()
        writer.writerows(rows(A))
    assert tool.read_run(str(good), tmp_path)[0]["critical_mass"] == "0.1"
    bad = tmp_path / "other.csv"
    bad.write_text("a,b\n1,2\n", encoding="utf-8")
    with pytest.raises(InputError, match="not a grasps.csv of the simulate stage"):
        tool.read_run(str(bad), tmp_path)
    with pytest.raises(InputError, match="no such file$"):
        tool.read_run(str(tmp_path / "gone.csv"), tmp_path)
    with pytest.raises(InputError, match="no such file or DVC experiment"):
        tool.read_run("no-such-experiment", tmp_path)
    with pytest.raises(InputError, match=r"grasps.csv: no such file \(run `dvc repro` first\)"):
        tool.read_run("workspace", tmp_path)
