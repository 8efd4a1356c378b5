"""The six object kinds of the paper and their meshes.

KINDS is the one list of kind names; every table and figure uses this order. SOURCES names the
two dense clouds every object has (``docs/data.md``). Each kind is built
upright, centred on the world z axis, turned by its yaw about z and lifted so that it rests
stably on the table at z = 0: prisms and the cylinder stand on an end face, the sphere and the
two-hemisphere object on their lowest point (the large dome down, the small dome on top, so the
ring of the large flat face is exposed and the object is not convex). Every mesh is watertight.

Sizes are drawn uniformly from the ranges of ``params.yaml`` (``generate.sizes``); every range
must keep the object's narrowest horizontal width within the Franka Panda hand's opening
(:data:`HAND_OPENING`), so that the simulation can grasp every object.
"""

from __future__ import annotations

from typing import Collection, Iterable, Mapping

import numpy as np
import trimesh

from stablegrasp.errors import InputError
from stablegrasp.params import (PARAMS_NAME, closest_name, missing_words, not_group_words,
                                unknown_words)

KINDS = ("sphere", "cylinder", "triangular_prism", "rectangular_prism", "octagonal_prism",
         "two_hemispheres")
SOURCES = ("sampled", "stitched")

#: The Franka Panda hand's full opening, m (each finger travels half of it).
HAND_OPENING = 0.08

#: The size names each kind draws from ``generate.sizes`` (metres, except the ratio).
SIZE_NAMES = {
    "sphere": ("radius",),
    "cylinder": ("radius", "height"),
    "triangular_prism": ("side", "height"),
    "rectangular_prism": ("lx", "ly", "lz"),
    "octagonal_prism": ("radius", "height"),
    "two_hemispheres": ("radius_large", "radius_ratio"),
}


def narrowest_width(kind: str, sizes: Mapping[str, float]) -> float:
    """The object's narrowest horizontal width (m), across which two fingers can close on it
    (the prisms' across flats, polygons of :func:`canonical_mesh` taken as exact)."""
    if kind in ("sphere", "cylinder"):
        return 2.0 * sizes["radius"]
    if kind == "triangular_prism":
        return sizes["side"] * np.sqrt(3.0) / 2.0
    if kind == "rectangular_prism":
        return min(sizes["lx"], sizes["ly"])
    if kind == "octagonal_prism":
        return 2.0 * sizes["radius"] * np.cos(np.pi / 8.0)
    if kind == "two_hemispheres":
        return 2.0 * sizes["radius_large"]
    raise ValueError(f"unknown kind {kind!r}; expected one of {', '.join(KINDS)}")


def check_size_ranges(ranges: object) -> None:
    """An InputError naming params.yaml unless ``generate.sizes`` (``ranges``) gives a range to
    every size name of every kind (:data:`SIZE_NAMES`; the ranges' values are ``params``'; a
    missing one, one no kind draws, or a kind that is no group, in ``params``' words for them),
    and the largest object of each kind fits the open hand (:data:`HAND_OPENING`)."""
    if isinstance(ranges, Mapping):
        _refuse_unknown("generate.sizes", ranges, SIZE_NAMES)
    for kind, names in SIZE_NAMES.items():
        key, present = f"generate.sizes.{kind}", isinstance(ranges, Mapping) and kind in ranges
        group = ranges[kind] if present else {}
        if not isinstance(group, Mapping):
            raise InputError(PARAMS_NAME, not_group_words(key, group, f"{key}.{names[0]}"))
        _refuse_unknown(key, group, names)
        missing = [name for name in names if name not in group]
        if missing:
            raise InputError(PARAMS_NAME, missing_words(key + (f".{missing[0]}" if present else ""),
                                                        f": {kind} draws {', '.join(names)}"))
        widest = narrowest_width(kind, {name: float(group[name][1]) for name in names})
        if widest > HAND_OPENING:
            raise InputError(PARAMS_NAME, f"generate.sizes.{kind} makes objects up to "
                                          f"{widest * 1000:.1f} mm across at their narrowest, "
                                          f"more than the hand's {HAND_OPENING * 1000:.0f} mm "
                                          f"opening")


def _refuse_unknown(key: str, found: Iterable, known: Collection[str]) -> None:
    """An InputError naming params.yaml for the first name of ``found`` under ``key`` that is
    not one of ``known``, with the one it most likely meant (``params``' words)."""
    unknown = [name for name in found if name not in known]
    if unknown:
        guess = closest_name(str(unknown[0]), known)
        raise InputError(PARAMS_NAME, unknown_words(f"{key}.{unknown[0]}",
                                                    guess and f"{key}.{guess}"))


def draw_sizes(kind: str, ranges: Mapping[str, Mapping[str, list]], rng: np.random.Generator
               ) -> dict[str, float]:
    """Sizes of one object of ``kind``, each uniform in ``ranges[kind][name] = [low, high]``.

    The two-hemisphere object also gets its derived ``radius_small`` (metres).
    """
    if kind not in SIZE_NAMES:
        raise ValueError(f"unknown kind {kind!r}; expected one of {', '.join(KINDS)}")
    sizes = {}
    for name in SIZE_NAMES[kind]:
        low, high = (float(v) for v in ranges[kind][name])
        sizes[name] = float(rng.uniform(low, high))
    if kind == "two_hemispheres":
        sizes["radius_small"] = sizes["radius_large"] * sizes["radius_ratio"]
    return sizes


def _hemispheres_profile(radius_large: float, radius_small: float, sections: int) -> np.ndarray:
    """``(m, 2)`` (radius, height) profile: the large dome from its lowest point up to its rim,
    inwards along the flat face to the small dome's rim, over the small dome to the axis."""
    arc = np.linspace(0.0, np.pi / 2, max(sections // 4, 4) + 1)
    large = np.column_stack([radius_large * np.sin(arc), radius_large * (1.0 - np.cos(arc))])
    small = np.column_stack([radius_small * np.cos(arc),
                             radius_large + radius_small * np.sin(arc)])
    large[0, 0] = small[-1, 0] = 0.0  # exactly on the axis, so the revolved solid is closed
    return np.vstack([large, small])


def _revolved(profile: np.ndarray, sections: int) -> trimesh.Trimesh:
    """``trimesh.creation.revolve`` of a ``(m, 2)`` (radius, height) profile in metres, about
    z in ``sections`` steps, built where its smallest nonzero radius is between 1 and 2, unless
    a coordinate would then pass 2^20.

    trimesh drops the faces of a revolution whose area is under ``trimesh.tol.merge`` (1e-8) in
    the units it is given: in metres that removed the faces near the pole of a dome under 5 mm
    in radius at 64 sections (the mesh then leaks), and at 1 024 sections a quarter of a 2 cm
    dome's volume. It merges vertices by rounding 1e8 times their coordinates to 64-bit
    integers, hence the bound. A power of two scales there and back exactly, so a mesh trimesh
    builds whole in metres is the same to the bit."""
    radii = np.abs(profile[:, 0])
    scale = 2.0 ** min(-np.floor(np.log2(radii[radii > 0].min())),
                       np.floor(np.log2(2.0 ** 20 / np.abs(profile).max())))
    mesh = trimesh.creation.revolve(profile * scale, sections=sections)
    mesh.apply_scale(1.0 / scale)
    return mesh


def _prism(radius: float, height: float, sections: int) -> trimesh.Trimesh:
    """An upright prism of ``sections`` sides (a cylinder's facets), its corners ``radius`` (m)
    from the z axis, centred at the origin (trimesh's cylinder, which takes ``|height|``)."""
    half = abs(float(height)) / 2.0
    return _revolved(np.array([[0.0, -half], [radius, -half], [radius, half], [0.0, half]]),
                     sections)


def canonical_mesh(kind: str, sizes: Mapping[str, float], sphere_subdivisions: int,
                   sections: int) -> trimesh.Trimesh:
    """The upright mesh of ``kind``: centred on the z axis, lowest point at z = 0, yaw 0."""
    if kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=sphere_subdivisions, radius=sizes["radius"])
    elif kind == "cylinder":
        mesh = _prism(sizes["radius"], sizes["height"], sections)
    elif kind == "triangular_prism":
        mesh = _prism(sizes["side"] / np.sqrt(3.0), sizes["height"], 3)
    elif kind == "rectangular_prism":
        mesh = trimesh.creation.box(extents=(sizes["lx"], sizes["ly"], sizes["lz"]))
    elif kind == "octagonal_prism":
        mesh = _prism(sizes["radius"], sizes["height"], 8)
    elif kind == "two_hemispheres":
        mesh = _revolved(_hemispheres_profile(sizes["radius_large"], sizes["radius_small"],
                                              sections), sections)
    else:
        raise ValueError(f"unknown kind {kind!r}; expected one of {', '.join(KINDS)}")
    mesh.apply_translation([0.0, 0.0, -mesh.bounds[0, 2]])
    return mesh


def build_mesh(kind: str, sizes: Mapping[str, float], yaw: float, sphere_subdivisions: int,
               sections: int) -> trimesh.Trimesh:
    """The object as it lies on the table: :func:`canonical_mesh` turned by ``yaw`` about z."""
    mesh = canonical_mesh(kind, sizes, sphere_subdivisions, sections)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0.0, 0.0, 1.0]))
    mesh.apply_translation([0.0, 0.0, -mesh.bounds[0, 2]])
    if not mesh.is_watertight:
        raise RuntimeError(f"{kind} mesh with sizes {dict(sizes)} is not watertight")
    return mesh


def mass_properties(mesh: trimesh.Trimesh, density: float) -> dict:
    """Mass (kg), centre of mass ``(3,)`` and inertia ``(3, 3)`` about it (world axes), uniform
    ``density`` (kg/m^3)."""
    mesh.density = float(density)
    return {
        "mass": float(mesh.mass),
        "center_of_mass": np.asarray(mesh.center_mass, dtype=np.float64),
        "inertia": np.asarray(mesh.moment_inertia, dtype=np.float64),
    }
