"""The evaluate stage: S on the mesh, the stability ratio, L2G's rule, and a tiny run."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import trimesh

from helpers_inference import SMALL_CONFIG, build_network, save_model
from stablegrasp.errors import InputError
from stablegrasp.evaluation import (EvaluationConfig, Paths, evaluate, mesh_pair_stability,
                                    reference_pairs, rule_matches, rule_scores, stability_ratio)
from stablegrasp.shapes import KINDS

SIZE = np.array([0.04, 0.03, 0.06])


@pytest.fixture(scope="module")
def box() -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=SIZE)
    mesh.apply_translation([0.0, 0.0, SIZE[2] / 2])
    return mesh


def _grasp(c, axis, theta=np.pi / 2):
    """A grasp centred on ``c`` along the unit ``axis``, 40 mm wide, at approach ``theta``."""
    from stablegrasp.grasp import Grasp

    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return Grasp(c1=c + 0.02 * axis, c2=c - 0.02 * axis, theta=theta)


def test_stability_ratio_cases():
    assert stability_ratio(3.0, 4.0) == 0.75
    assert stability_ratio(0.0, 4.0) == 0.0
    assert stability_ratio(1.0, 0.0) == 1.0 and stability_ratio(0.0, 0.0) == 0.0


def test_rule_matches_distance_angle_and_swap():
    centre = np.array([0.0, 0.0, 0.03])
    gt = [_grasp(centre, [1, 0, 0.1])]
    tilt = np.radians(20.0)
    cases = {
        "same": (_grasp(centre, [1, 0, 0.1]), True),
        "swapped": (_grasp(centre, [-1, 0, -0.1]), True),
        "20 mm away": (_grasp(centre + [0, 0.02, 0], [1, 0, 0.1]), True),
        "30 mm away": (_grasp(centre + [0, 0.03, 0], [1, 0, 0.1]), False),
        "axis 20 deg": (_grasp(centre, [np.cos(tilt), np.sin(tilt), 0.1]), True),
        "axis 40 deg": (_grasp(centre, [np.cos(2 * tilt), np.sin(2 * tilt), 0.1]), False),
        "approach 20 deg": (_grasp(centre, [1, 0, 0.1], np.pi / 2 + tilt), True),
        "approach 40 deg": (_grasp(centre, [1, 0, 0.1], np.pi / 2 + 2 * tilt), False),
    }
    got = rule_matches([g for g, _ in cases.values()], gt, 0.025, 30.0)[:, 0]
    assert dict(zip(cases, got.tolist())) == {name: want for name, (_, want) in cases.items()}


def test_rule_scores_success_counts_the_top_and_coverage_all():
    config = EvaluationConfig()
    c = np.array([0.0, 0.0, 0.03])
    positives = [_grasp(c, [1, 0, 0]), _grasp(c, [0, 1, 0])]
    predicted = [_grasp(c + [0.1, 0, 0], [1, 0, 0]), _grasp(c, [0, 1, 0])]
    assert rule_scores(predicted, positives, 1, config) == (0.0, 0.5)
    assert rule_scores(predicted, positives, 2, config) == (0.5, 0.5)
    assert rule_scores([], positives, 1, config) == (0.0, 0.0)


def test_reference_pairs_are_the_labels_best():
    S = np.zeros((4, 4))
    for (i, j), s in {(0, 1): 1.0, (1, 2): 10.0, (0, 3): 9.5, (2, 3): 4.0}.items():
        S[i, j] = S[j, i] = s
    assert reference_pairs(S, 2).tolist() == [[1, 2], [0, 3]]


def test_config_from_params_takes_train_keys_and_rejects_unknown():
    params = {"evaluate": {"top": 2}, "train": {"positive_ratio": 0.8, "cloud_source": "sampled"}}
    config = EvaluationConfig.from_params(params)
    assert (config.top, config.positive_ratio, config.cloud_source) == (2, 0.8, "sampled")
    assert config.success_key == "success_at_0.9"
    with pytest.raises(InputError, match="unknown evaluate keys"):
        EvaluationConfig.from_params({"evaluate": {"topp": 1}})
    with pytest.raises(InputError, match="unknown evaluate keys"):  # train's to set (helper-37)
        EvaluationConfig.from_params({"evaluate": {"positive_ratio": 0.7}})


def _s(box, a, b, config):
    return mesh_pair_stability(box, np.array(a), np.array(b), center=box.center_mass,
                               mass=box.volume * 700.0, config=config, radius=0.045,
                               edge_tolerance=0.001)


def test_mesh_stability_ratio_on_a_box_where_the_best_grasp_is_known(box):
    from stablegrasp.mechanics import StabilityConfig

    config = StabilityConfig(n_directions=256)
    # Contacts a little off the surface snap onto the side faces; through the centre of mass,
    # across the wider side, is the best of these grasps.
    best = _s(box, [0.021, 0.0, 0.03], [-0.021, 0.0, 0.03], config)
    assert best > 0
    assert stability_ratio(_s(box, [0.02, 0.0, 0.03], [-0.02, 0.0, 0.03], config), best) == pytest.approx(1.0)
    assert 0 < stability_ratio(_s(box, [0.02, 0.0, 0.055], [-0.02, 0.0, 0.055], config), best) < 1
    assert 0 < stability_ratio(_s(box, [0.0, 0.015, 0.03], [0.0, -0.015, 0.03], config), best) < 1
    assert stability_ratio(_s(box, [0.02, 0.01, 0.03], [0.02, -0.01, 0.02], config), best) == 0.0


def _params(**evaluate):
    return {"base": {"seed": 3}, "label": {"n_directions": 64, "n_jobs": 1},
            "train": {"cloud_source": "stitched", "positive_ratio": 0.9},
            "evaluate": {"top": 1, "success_threshold": 0.9, **evaluate}}


class _Oracle:
    """Predicts exactly the labels' best keypoint pair of the object whose cloud it is given."""

    def __init__(self, root):
        self.root = root

    def with_refinement(self, **changes):
        return self

    def predict(self, points, top=None, refine=None):
        from stablegrasp.grasp import Grasp

        for folder in (self.root / "data/objects").iterdir():
            if np.allclose(np.load(folder / "stitched.npy").T, points):
                kp = np.load(self.root / "data/keypoints" / folder.name / "stitched.npy")[:3].T
                i, j = np.load(self.root / "data/labels" / folder.name / "stitched.npz")["best_pair"]
                return [Grasp(c1=kp[i].astype(float), c2=kp[j].astype(float), theta=np.pi / 2,
                              score=1.0)]
        raise AssertionError("unknown cloud")


def test_evaluate_an_oracle_scores_one(tmp_path, monkeypatch):
    from helpers_inference import write_dataset
    from stablegrasp.inference import Predictor

    ids = write_dataset(tmp_path)
    monkeypatch.setattr(Predictor, "load", classmethod(lambda cls, *a, **k: _Oracle(tmp_path)))
    metrics = evaluate(_params(reference_pairs=1), Paths.under(tmp_path))
    for kind in ("rectangular_prism", "cylinder"):
        assert metrics[kind]["objects"] == 1
        assert metrics[kind]["stability_ratio"] == pytest.approx(1.0)
        assert metrics[kind]["success_at_0.9"] == 1.0
        assert metrics[kind]["rule_success"] == 1.0
    rows = list(csv.DictReader((tmp_path / "reports/figures/predictor/objects.csv").open()))
    assert [r["object"] for r in rows] == ids
    assert all(float(r["s_reference"]) > 0 for r in rows)


def test_evaluate_writes_the_contract_files_deterministically(tmp_path):
    from helpers_inference import write_dataset

    write_dataset(tmp_path)
    save_model(tmp_path / "models", build_network(), SMALL_CONFIG)
    paths = Paths.under(tmp_path)
    metrics = evaluate(_params(reference_pairs=2), paths)
    written = json.loads(paths.metrics.read_text())
    assert set(written) == set(KINDS) | {"latency_ms", "latency_network_ms"}
    assert written["latency_ms"] > 0 and written["latency_network_ms"] > 0
    for kind in ("rectangular_prism", "cylinder"):
        figures = written[kind]
        assert {"stability_ratio", "success_at_0.9", "rule_success", "coverage",
                "stability_ratio_network", "success_at_0.9_network",
                "stability_ratio_centroid", "success_at_0.9_centroid"} <= set(figures)
        assert figures["stability_ratio"] >= 0 and 0 <= figures["coverage"] <= 1
    assert written["sphere"]["objects"] == 0
    first = (paths.figures / "objects.csv").read_bytes()
    for name in ("stability_ratio.png", "examples.png"):
        assert (paths.figures / name).read_bytes()[:4] == b"\x89PNG"
    again = evaluate(_params(reference_pairs=2), paths)
    assert (paths.figures / "objects.csv").read_bytes() == first
    assert {k: v for k, v in again.items() if not k.startswith("latency")} == \
        {k: v for k, v in metrics.items() if not k.startswith("latency")}


def test_evaluate_without_a_test_split_is_an_input_error(tmp_path):
    (tmp_path / "models").mkdir()
    (tmp_path / "models/split.json").write_text('{"train": ["a"]}')
    with pytest.raises(InputError, match="test"):
        evaluate(_params(), Paths.under(tmp_path))


def test_rule_matches_a_horizontal_grasp_named_the_other_way_round():
    centre = np.array([0.0, 0.0, 0.03])
    gt = [_grasp(centre, [1, 0, 0], np.pi / 2 - 0.4)]
    mirrored = _grasp(centre, [-1, 0, 0], np.pi / 2 + 0.4)
    assert rule_matches([mirrored], gt, 0.025, 30.0)[0, 0]
    assert not rule_matches([_grasp(centre, [-1, 0, 0], np.pi / 2 - 0.4)], gt, 0.025, 30.0)[0, 0]
