"""The six kinds: watertight meshes resting stably at z = 0, sizes in range, graspable widths."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from helpers_data import tiny_generate_params
from stablegrasp import shapes
from stablegrasp.errors import InputError

GEN = tiny_generate_params()
SUBDIV, SECTIONS = GEN["mesh"]["sphere_subdivisions"], GEN["mesh"]["sections"]


def _mesh(kind: str, seed: int = 0, yaw: float = 0.7) -> tuple[dict, trimesh.Trimesh]:
    sizes = shapes.draw_sizes(kind, GEN["sizes"], np.random.default_rng(seed))
    return sizes, shapes.build_mesh(kind, sizes, yaw, SUBDIV, SECTIONS)


def _narrowest_horizontal_width(mesh: trimesh.Trimesh, directions: int = 360) -> float:
    angles = np.linspace(0.0, np.pi, directions, endpoint=False)
    dirs = np.column_stack([np.cos(angles), np.sin(angles)])
    proj = mesh.vertices[:, :2] @ dirs.T
    return float(np.min(proj.max(axis=0) - proj.min(axis=0)))


@pytest.mark.parametrize("kind", shapes.KINDS)
def test_mesh_is_watertight_and_rests_on_the_table(kind):
    sizes, mesh = _mesh(kind)
    assert mesh.is_watertight and mesh.volume > 0
    assert mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-12)
    com = mesh.center_mass
    if kind in ("sphere", "two_hemispheres"):
        # on a dome: stable when the centre of mass is below the dome's centre (a sphere's is
        # at it: neutral)
        assert np.allclose(com[:2], 0.0, atol=1e-6)
        if kind == "sphere":
            assert com[2] == pytest.approx(sizes["radius"], rel=1e-3)
        else:
            assert com[2] < 0.95 * sizes["radius_large"]
    else:
        base = mesh.vertices[np.abs(mesh.vertices[:, 2]) < 1e-9][:, :2]
        hull = ConvexHull(base)
        margin = hull.equations[:, :2] @ com[:2] + hull.equations[:, 2]
        assert np.all(margin < -1e-3)  # at least a millimetre inside the footprint


@pytest.mark.parametrize("kind", shapes.KINDS)
def test_sizes_lie_in_their_ranges(kind):
    rng = np.random.default_rng(3)
    for _ in range(200):
        sizes = shapes.draw_sizes(kind, GEN["sizes"], rng)
        for name, (low, high) in GEN["sizes"][kind].items():
            assert low <= sizes[name] <= high
    if kind == "two_hemispheres":
        assert sizes["radius_small"] == pytest.approx(sizes["radius_large"] * sizes["radius_ratio"])


@pytest.mark.parametrize("kind", shapes.KINDS)
def test_the_largest_object_of_each_kind_fits_the_panda_hand(kind):
    largest = {name: float(high) for name, (low, high) in GEN["sizes"][kind].items()}
    if kind == "two_hemispheres":
        largest["radius_small"] = largest["radius_large"] * largest["radius_ratio"]
    mesh = shapes.build_mesh(kind, largest, 0.3, SUBDIV, SECTIONS)
    assert _narrowest_horizontal_width(mesh) <= shapes.HAND_OPENING
    shapes.check_size_ranges(GEN["sizes"])


@pytest.mark.parametrize("kind, name, problem", [
    ("spheer", None, "generate.sizes.spheer is not a key the pipeline reads (did you mean "
                     "generate.sizes.sphere?)"),
    ("sphere", "radiuss", "generate.sizes.sphere.radiuss is not a key the pipeline reads (did "
                          "you mean generate.sizes.sphere.radius?)"),
    ("cylinder", "length", "generate.sizes.cylinder.length is not a key the pipeline reads: its "
                           "value would be ignored"),
])
def test_a_size_no_kind_draws_is_refused(kind, name, problem):
    """A misspelt size had been ignored beside the right one, or named only as the right one
    missing."""
    ranges = {k: dict(v) for k, v in GEN["sizes"].items()}
    if name is None:
        ranges[kind] = {"radius": [0.01, 0.02]}
    else:
        ranges[kind][name] = [0.01, 0.02]
    with pytest.raises(InputError) as err:
        shapes.check_size_ranges(ranges)
    assert str(err.value).startswith(f"params.yaml: {problem}")


@pytest.mark.parametrize("kind", shapes.KINDS)
def test_narrowest_width_is_the_meshes(kind):
    """The formula the size check uses, against the mesh measured over 3600 directions (the
    64-gons and the icosphere are a little narrower than their circles: within 0.6 %)."""
    for seed in range(5):
        sizes, mesh = _mesh(kind, seed=seed, yaw=0.3 * seed)
        measured = _narrowest_horizontal_width(mesh, directions=3600)
        assert measured == pytest.approx(shapes.narrowest_width(kind, sizes), rel=6e-3)


def test_volumes_match_the_formulas():
    r, h = 0.03, 0.08
    sphere = shapes.canonical_mesh("sphere", {"radius": r}, SUBDIV, SECTIONS)
    assert sphere.volume == pytest.approx(4 / 3 * np.pi * r ** 3, rel=0.01)
    box = shapes.canonical_mesh("rectangular_prism", {"lx": 0.02, "ly": 0.05, "lz": h}, 1, 8)
    assert box.volume == pytest.approx(0.02 * 0.05 * h, rel=1e-9)
    tri = shapes.canonical_mesh("triangular_prism", {"side": 0.05, "height": h}, 1, 8)
    assert tri.volume == pytest.approx(np.sqrt(3) / 4 * 0.05 ** 2 * h, rel=1e-9)
    octa = shapes.canonical_mesh("octagonal_prism", {"radius": r, "height": h}, 1, 8)
    assert octa.volume == pytest.approx(2 * np.sqrt(2) * r ** 2 * h, rel=1e-9)
    sizes = {"radius_large": 0.03, "radius_ratio": 0.5, "radius_small": 0.015}
    domes = shapes.canonical_mesh("two_hemispheres", sizes, SUBDIV, SECTIONS)
    assert domes.volume == pytest.approx(2 / 3 * np.pi * (0.03 ** 3 + 0.015 ** 3), rel=0.01)
    assert domes.extents[2] == pytest.approx(0.045, rel=1e-9)


@pytest.mark.parametrize("sections", [64, 128, 1024])
@pytest.mark.parametrize("radius_large, ratio", [(0.01, 0.45), (0.005, 0.5), (0.026, 0.47),
                                                 (0.038, 0.01), (0.2, 0.99), (5.0, 0.01)])
def test_revolved_meshes_are_whole_at_any_size_and_sections(radius_large, ratio, sections):
    """trimesh drops a revolution's faces under 1e-8 in area, in its units: in metres that left
    holes near the pole of a dome under 5 mm at 64 sections, and of a 1.2 cm one at 128
    (`generate` stopped with "not watertight"), and lost a quarter of a dome's volume at 1024."""
    sizes = {"radius_large": radius_large, "radius_small": radius_large * ratio}
    domes = shapes.build_mesh("two_hemispheres", sizes, 0.3, SUBDIV, sections)
    volume = 2.0 / 3.0 * np.pi * (radius_large ** 3 + sizes["radius_small"] ** 3)
    assert domes.is_watertight and domes.volume == pytest.approx(volume, rel=5e-3)
    assert len(domes.faces) == 4 * sections * max(sections // 4, 4)  # none dropped
    rod = shapes.build_mesh("cylinder", {"radius": radius_large * ratio, "height": radius_large},
                            0.3, SUBDIV, sections)
    assert rod.is_watertight and len(rod.faces) == 4 * sections


def test_two_hemispheres_is_not_convex_and_exposes_the_ring():
    sizes, mesh = _mesh("two_hemispheres")
    assert not mesh.is_convex
    ring = (np.abs(mesh.face_normals[:, 2] - 1.0) < 1e-9) & (
        np.abs(mesh.triangles_center[:, 2] - sizes["radius_large"]) < 1e-9)
    expected = np.pi * (sizes["radius_large"] ** 2 - sizes["radius_small"] ** 2)
    assert mesh.area_faces[ring].sum() == pytest.approx(expected, rel=0.02)


def test_yaw_turns_the_object_about_z():
    sizes = {"lx": 0.02, "ly": 0.06, "lz": 0.05}
    mesh = shapes.build_mesh("rectangular_prism", sizes, np.pi / 2, 1, 8)
    assert mesh.extents == pytest.approx([0.06, 0.02, 0.05])


def test_mass_properties_follow_the_density():
    _, mesh = _mesh("cylinder")
    props = shapes.mass_properties(mesh, 700.0)
    assert props["mass"] == pytest.approx(700.0 * mesh.volume)
    inertia = props["inertia"]
    assert np.allclose(inertia, inertia.T) and np.all(np.linalg.eigvalsh(inertia) > 0)


def test_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="unknown kind"):
        shapes.draw_sizes("cone", GEN["sizes"], np.random.default_rng(0))
