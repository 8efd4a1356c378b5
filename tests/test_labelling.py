"""The label stage: files and metrics, resuming, pruning, and the CLI (the dask backend: test_cluster)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers_data import on_a_table
from helpers_mechanics import shape_cloud

from stablegrasp import cli
from stablegrasp.errors import InputError
from stablegrasp.labelling import label_dataset
from stablegrasp.storage import load_npz, save_json, save_npy

GROUP = {"mu": 0.5, "torsion_k": "1.0e4", "torsion_alpha": 2.0, "n_max": 20.0, "f_ref": 5.0,
         "torque_length": "object_radius", "gravity": True, "g": 9.81, "n_directions": 64,
         "n_jobs": 1, "backend": "loky", "scheduler": ""}
KINDS = ("cylinder", "rectangular_prism")


def _dataset(root: Path, count: int = 10) -> tuple[Path, Path]:
    objects, keypoints = root / "objects", root / "keypoints"
    rows = []
    for index, kind in enumerate(KINDS):
        oid = f"{kind}_{index:03d}"
        rows.append({"id": oid, "kind": kind})
        rng = np.random.default_rng(index)
        p, n, c, m = shape_cloud(kind, rng, count)
        save_json(objects / oid / "meta.json", {"id": oid, "kind": kind, "mass": m,
                                                "center_of_mass": c.tolist()})
        for source in ("sampled", "stitched"):
            save_npy(keypoints / oid / f"{source}.npy",
                     np.hstack([p, n]).T.astype(np.float32))
    save_json(objects / "index.json", {"objects": rows})
    return objects, keypoints


def _run(root: Path, group=GROUP, figures=False):
    objects, keypoints = root / "objects", root / "keypoints"
    return label_dataset(objects, keypoints, root / "labels", root / "metrics.json",
                         root / "figures" if figures else None, group)


def test_labels_files_metrics_and_figures(tmp_path):
    _dataset(tmp_path)
    metrics = _run(tmp_path, figures=True)
    assert metrics["clouds"] == 4 and metrics["computed"] == 4
    for kind in KINDS:
        assert 0 < metrics["holding_fraction"][kind] < 1
        assert metrics["mean_best_S"][kind] > 0
        assert (tmp_path / "figures" / f"{kind}.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "metrics.json").read_text())["clouds"] == 4
    assert metrics["direction_set_error"]["max"] < 0.5
    data = load_npz(tmp_path / "labels" / "cylinder_000" / "sampled.npz")
    assert set(data) == {"S", "epsilon", "force_closure", "best_pair", "fingerprint"}
    S = data["S"]
    assert S.shape == (10, 10) and S.dtype == np.float64
    np.testing.assert_array_equal(S, S.T)
    assert data["force_closure"].dtype == bool and data["best_pair"].dtype == np.int64
    i, j = data["best_pair"]
    assert S[i, j] == S.max() > 0
    assert len(str(data["fingerprint"])) == 64


def test_resume_recompute_and_prune(tmp_path):
    objects, _ = _dataset(tmp_path)
    _run(tmp_path)
    path = tmp_path / "labels" / "cylinder_000" / "sampled.npz"
    before = path.read_bytes()
    assert _run(tmp_path)["computed"] == 0
    assert path.read_bytes() == before
    meta = json.loads((objects / "cylinder_000" / "meta.json").read_text())
    meta["mass"] *= 1.5
    save_json(objects / "cylinder_000" / "meta.json", meta)
    (tmp_path / "labels" / "rectangular_prism_001" / ".stitched.npz.tmp").write_bytes(b"half")
    assert _run(tmp_path)["computed"] == 2
    assert path.read_bytes() != before
    assert not (tmp_path / "labels" / "rectangular_prism_001" / ".stitched.npz.tmp").exists()
    save_json(objects / "index.json", {"objects": [{"id": "cylinder_000", "kind": "cylinder"}]})
    assert _run(tmp_path)["clouds"] == 2
    assert not (tmp_path / "labels" / "rectangular_prism_001").exists()


def test_other_cpu_kernels_recompute_every_label(tmp_path, monkeypatch):
    """The kernels in force (stablegrasp.kernels) move a label's last bits: a labels file made
    under others is stale."""
    _dataset(tmp_path)
    assert _run(tmp_path)["computed"] == 4
    monkeypatch.setenv("OPENBLAS_CORETYPE", "Prescott")
    assert _run(tmp_path)["computed"] == 4
    assert _run(tmp_path)["computed"] == 0


def test_a_resumed_run_takes_times_from_the_record_and_drops_malformed_entries(tmp_path, caplog):
    _dataset(tmp_path)
    objects, keypoints, times = tmp_path / "objects", tmp_path / "keypoints", tmp_path / "times.json"

    def run():
        return label_dataset(objects, keypoints, tmp_path / "labels", tmp_path / "metrics.json",
                             None, GROUP, times_path=times)

    first = run()
    record = json.loads(times.read_text())
    assert first["seconds_per_cloud"]["timed"] == 4 and len(record) == 4
    assert run()["seconds_per_cloud"] == first["seconds_per_cloud"]  # all four from the record
    keys = sorted(record)
    record[keys[0]] = 5
    record[keys[1]] = {**record[keys[1]], "seconds": "fast"}
    record[keys[2]] = {**record[keys[2]], "coarse_error": [[0.1]]}
    times.write_text(json.dumps(record))
    with caplog.at_level("WARNING"):
        resumed = run()
    assert resumed["computed"] == 0 and resumed["seconds_per_cloud"]["timed"] == 1
    assert "dropped 3 malformed entries" in caplog.text
    assert sorted(json.loads(times.read_text())) == [keys[3]]


def test_bad_input_is_one_line(tmp_path):
    objects, keypoints = _dataset(tmp_path)
    save_npy(keypoints / "cylinder_000" / "sampled.npy", np.zeros((5, 4), np.float32))
    with pytest.raises(InputError, match="sampled.npy.*6, n"):
        _run(tmp_path)
    with pytest.raises(InputError, match="backend"):
        _run(tmp_path, {**GROUP, "backend": "spark"})
    with pytest.raises(InputError, match="mu"):
        _run(tmp_path, {**GROUP, "mu": -1})


def test_cli_label_prints_top_pairs(tmp_path, capsys):
    rng = np.random.default_rng(4)
    p, n, _, _ = shape_cloud("rectangular_prism", rng, 300)
    cloud = tmp_path / "box.npy"
    np.save(cloud, np.hstack([p, n]))
    assert cli.main(["label", str(cloud), "--top", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["keypoints"] == 50 and len(out["pairs"]) == 3
    scores = [pair["S"] for pair in out["pairs"]]
    assert scores == sorted(scores, reverse=True) and scores[0] > 0
    assert out["mass"] == pytest.approx(700 * 0.05 * 0.04 * 0.07, rel=0.1)
    assert cli.main(["label", str(cloud), "--top", "2"]) == 0
    text = capsys.readouterr().out
    assert "rank" in text and len(text.strip().splitlines()) == 4
    # every pair: those S on a prefix of the directions only are marked, and the mark explained
    assert cli.main(["label", str(cloud), "--top", "2000", "--json"]) == 0
    pairs = json.loads(capsys.readouterr().out)["pairs"]
    estimated = sum(not pair["exact"] for pair in pairs)
    assert len(pairs) == 50 * 49 // 2 and 0 < estimated < len(pairs)
    assert cli.main(["label", str(cloud), "--top", "2000"]) == 0
    captured = capsys.readouterr()
    rows = captured.out.strip().splitlines()
    assert sum(row.split()[3].startswith("~") for row in rows[2:-1]) == estimated
    assert rows[-1].startswith("~: S on a prefix of the direction set")
    assert captured.err == ""  # no point of the prism lies apart


def test_cli_label_says_a_stray_point_is_taken_as_the_objects(tmp_path, capsys):
    """A point 1 m off multiplies the hull's mass: stderr names it, and the answer is the cloud's
    as given (not silently cleaned)."""
    rng = np.random.default_rng(4)
    p, n, _, _ = shape_cloud("rectangular_prism", rng, 300)
    cloud = tmp_path / "stray.npy"
    np.save(cloud, np.vstack([np.hstack([p, n]), [*(p.mean(axis=0) + [1.0, 0, 0]), 1.0, 0, 0]]))
    assert cli.main(["label", str(cloud), "--top", "1", "--json"]) == 0
    captured = capsys.readouterr()
    answer = json.loads(captured.out)
    assert answer["mass"] > 5 * 700 * 0.05 * 0.04 * 0.07
    assert captured.err.startswith(f"stablegrasp: {cloud}: 1 of its 301 points lies apart from "
                                   "the rest")
    [warning] = answer["warnings"]  # the JSON carries what stderr says
    assert warning["kind"] == "points_apart" and warning["points"] == 1
    assert captured.err == f"stablegrasp: {cloud}: {warning['message']}\n"


def test_cli_label_says_a_table_beside_the_object_is_taken_as_the_objects(tmp_path, capsys):
    """A scan that took in the table gives the table's hull and mass: stderr and the JSON name
    the plane, and the answer is the cloud's as given."""
    points, on_table = on_a_table(0.3)
    cloud = tmp_path / "on_table.npy"
    np.save(cloud, points)
    assert cli.main(["label", str(cloud), "--top", "1", "--json"]) == 0
    captured = capsys.readouterr()
    answer = json.loads(captured.out)
    assert answer["mass"] > 10 * 700 * 0.05 * 0.04 * 0.07
    [warning] = answer["warnings"]
    assert warning["kind"] == "table_plane" and on_table <= warning["points"] < on_table + 60
    assert abs(warning["normal"][2]) > 0.999 and warning["reach"] > 3.0
    assert captured.err.endswith(f"stablegrasp: {cloud}: {warning['message']}\n")
    assert warning["message"].startswith(f"{warning['points']} of its 3000 points lie in one "
                                         "plane that reaches ")
    assert answer["table_crop"] is None


def test_cli_label_crop_table_labels_the_object_alone(tmp_path, capsys):
    """With --crop-table the table goes: the mass is the box's (5 x 4 x 7 cm of 700 kg/m^3,
    less what its 147 points' hull misses), nothing is left to warn of, and stderr and the JSON
    say what went; on a cloud with no table, nothing goes and stderr says so."""
    points, on_table = on_a_table(0.3)
    cloud = tmp_path / "on_table.npy"
    np.save(cloud, points)
    assert cli.main(["label", str(cloud), "--top", "1", "--json", "--crop-table"]) == 0
    captured = capsys.readouterr()
    answer = json.loads(captured.out)
    crop = answer["table_crop"]
    assert on_table <= crop["points"] < on_table + 60 and answer["points"] == 3000 - crop["points"]
    assert crop["normal"][2] > 0.999 and answer["warnings"] == []
    assert 0.93 * 0.098 < answer["mass"] < 0.098  # a band of the tolerance's 4.2 mm: 0.090 kg
    assert captured.err.endswith(f"stablegrasp: {cloud}: {crop['message']}\n")
    assert crop["message"].startswith(f"cropped at its table or floor: {crop['points']} of its "
                                      "3000 points left out, those within ")
    box = tmp_path / "box.npy"
    np.save(box, points[on_table:])
    assert cli.main(["label", str(box), "--top", "1", "--json", "--crop-table"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["table_crop"] == {
        "points": 0, "apart": 0, "normal": None, "offset": None, "tolerance": None, "band": None,
        "message": "--crop-table found no table or floor to crop; the cloud is taken whole"}
    assert captured.err.endswith(f"stablegrasp: {box}: --crop-table found no table or floor to "
                                 "crop; the cloud is taken whole\n")
    floor = np.column_stack([np.random.default_rng(1).uniform(-1.0, 1.0, (3000, 2)),
                             np.full(3000, -0.7)])  # a floor below the table: cropped first
    two = tmp_path / "two.npy"
    np.save(two, np.vstack([points, floor]))
    assert cli.main(["label", str(two), "--top", "1", "--json", "--crop-table"]) == 0
    answer = json.loads(capsys.readouterr().out)
    [warning] = answer["warnings"]
    assert answer["table_crop"]["points"] == 3000 and answer["table_crop"]["offset"] == (
        pytest.approx(-0.7, abs=1e-3))
    assert "(a second table or floor the scan took in?)" in warning["message"]
    assert warning["message"].endswith("; --crop-table crops one, the plane that reaches furthest: "
                                       "crop this one yourself)")


def test_cli_label_crop_table_names_a_mat_apart_from_the_object(tmp_path, capsys):
    """A mat on the table beside the box is kept with it (it stands above the crop's band), and
    stderr and the JSON say how many of the points kept lie apart from the rest."""
    points, on_table = on_a_table(0.3, count=2000)
    mat = np.hypot(points[:on_table, 0] - 0.15, points[:on_table, 1]) < 0.05
    points[:on_table][mat, 2] += 3e-3
    cloud = tmp_path / "mat.npy"
    np.save(cloud, points)
    assert cli.main(["label", str(cloud), "--top", "1", "--json", "--crop-table"]) == 0
    captured = capsys.readouterr()
    crop = json.loads(captured.out)["table_crop"]
    assert 0.9 * np.count_nonzero(mat) <= crop["apart"] <= np.count_nonzero(mat)
    assert crop["message"].endswith(f"; {crop['apart']} of the points kept lie apart from the "
                                    "largest group of them along the table (a mat or a second "
                                    "object on it, taken as the object's? crop it yourself)")
    assert f"stablegrasp: {cloud}: {crop['message']}\n" in captured.err


def test_cli_label_bad_file_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((4, 7)))
    assert cli.main(["label", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("stablegrasp: error:") and len(err.splitlines()) == 1


def test_hull_mass_properties_are_the_hulls_volume_centroid_and_mass():
    """On points of a random non-symmetric solid, the hull's centre and mass are trimesh's
    volume integrals of the same hull (interior points change nothing); a flat cloud is refused."""
    import trimesh

    from stablegrasp.labelling import hull_mass_properties

    gen = np.random.default_rng(3)
    points = gen.uniform(0.0, 1.0, size=(300, 3)) ** 3 * [0.05, 0.03, 0.08] + [0.2, -0.1, 0.4]
    hull = trimesh.convex.convex_hull(points)
    centre, mass = hull_mass_properties(points, 700.0, "solid.npy")
    assert centre == pytest.approx(hull.center_mass, abs=1e-12)
    assert mass == pytest.approx(700.0 * hull.volume, rel=1e-12)
    inside = np.vstack([points, np.full((50, 3), hull.center_mass)])
    assert hull_mass_properties(inside, 700.0, None)[1] == pytest.approx(mass, rel=1e-12)
    flat = points.copy()
    flat[:, 2] = 0.4
    with pytest.raises(InputError, match="flat.npy.*the cloud is flat"):
        hull_mass_properties(flat, 700.0, "flat.npy")
