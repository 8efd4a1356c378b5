"""Simulated depth cameras and the paper's stitched clouds; normals for clouds that have none.

Depth cameras are pinholes (x right, y down, z forward) around the object, looking at its centre.
They render the object and the table by ray casting (open3d's ``RaycastingScene``). open3d's
``create_rays_pinhole`` gives ray directions ``R^T K^-1 (u + 0.5, v + 0.5, 1)``, whose component
along the optical axis is 1, so the ray parameter ``t_hit`` is already the depth in metres along
that axis, and back-projection uses pixel centres at ``u + 0.5``. The depth gets axial Gaussian
noise ``sigma(z) = base + quadratic * z^2``. Stitching back-projects every image to the world,
merges them, removes the table (points below a clearance), voxel-downsamples, estimates normals
and turns each towards the cameras that saw its voxel (so, outward), and resamples to a fixed
count. The underside on the table is never seen, as with real cameras.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import open3d as o3d
import trimesh

from stablegrasp.errors import InputError
from stablegrasp.params import PARAMS_NAME

#: Half the side of the table box (m) and its thickness (m): far larger than any object.
TABLE_HALF_SIZE = 1.0
TABLE_THICKNESS = 0.05
#: Below this length a vector is treated as zero (normals, viewing directions).
DEGENERATE = 1e-12
#: Neighbours for :func:`estimate_normals` when the caller gives none.
DEFAULT_NEIGHBOURS = 20


@dataclass(frozen=True)
class Camera:
    """A pinhole depth camera: image ``width`` x ``height`` pixels, intrinsics in pixels,
    ``extrinsic`` ``(4, 4)`` world-to-camera."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    extrinsic: np.ndarray

    @property
    def intrinsic(self) -> np.ndarray:
        """``(3, 3)`` K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def position(self) -> np.ndarray:
        """``(3,)`` the optical centre in the world."""
        rot, trans = self.extrinsic[:3, :3], self.extrinsic[:3, 3]
        return -rot.T @ trans

    def to_json(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy, "extrinsic": self.extrinsic.tolist(),
                "position": self.position.tolist()}

    @classmethod
    def from_json(cls, data: dict) -> "Camera":
        return cls(int(data["width"]), int(data["height"]), float(data["fx"]), float(data["fy"]),
                   float(data["cx"]), float(data["cy"]),
                   np.asarray(data["extrinsic"], dtype=np.float64))


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``(4, 4)`` world-to-camera extrinsic of a camera at ``position`` ``(3,)`` looking at
    ``target`` ``(3,)``, its image x axis horizontal (the camera is not rolled)."""
    position = np.asarray(position, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rot = np.vstack([right, down, forward])
    extrinsic = np.eye(4)
    extrinsic[:3, :3] = rot
    extrinsic[:3, 3] = -rot @ position
    return extrinsic


def ring_cameras(target: np.ndarray, count: int, width: int, height: int, fov_deg: float,
                 distance: float, elevation_deg: float, azimuth_offset: float) -> list[Camera]:
    """``count`` cameras at ``distance`` (m) from ``target`` ``(3,)``, ``elevation_deg`` above
    its horizon, azimuths evenly spread from ``azimuth_offset`` (rad); horizontal field of view
    ``fov_deg``, square pixels."""
    fx = width / 2.0 / np.tan(np.radians(fov_deg) / 2.0)
    elevation = np.radians(elevation_deg)
    cameras = []
    for azimuth in azimuth_offset + 2.0 * np.pi * np.arange(count) / count:
        offset = distance * np.array([np.cos(elevation) * np.cos(azimuth),
                                      np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
        cameras.append(Camera(int(width), int(height), float(fx), float(fx), width / 2.0,
                              height / 2.0, look_at(np.asarray(target) + offset, target)))
    return cameras


def _tensor_mesh(mesh: trimesh.Trimesh) -> o3d.t.geometry.TriangleMesh:
    return o3d.t.geometry.TriangleMesh(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.int32)))


def make_scene(mesh: trimesh.Trimesh, table: bool = True) -> o3d.t.geometry.RaycastingScene:
    """A ray-casting scene of ``mesh`` and, with ``table``, a large box whose top is z = 0."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(_tensor_mesh(mesh))
    if table:
        box = trimesh.creation.box(extents=(2 * TABLE_HALF_SIZE, 2 * TABLE_HALF_SIZE,
                                            TABLE_THICKNESS))
        box.apply_translation([0.0, 0.0, -TABLE_THICKNESS / 2.0])
        scene.add_triangles(_tensor_mesh(box))
    return scene


def render_depth(scene: o3d.t.geometry.RaycastingScene, camera: Camera) -> np.ndarray:
    """``(height, width)`` float32 noiseless depth (m along the optical axis), 0 where no hit."""
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(camera.intrinsic), o3d.core.Tensor(camera.extrinsic),
        camera.width, camera.height)
    t_hit = scene.cast_rays(rays)["t_hit"].numpy()
    return np.where(np.isfinite(t_hit), t_hit, 0.0).astype(np.float32)


def add_depth_noise(depth: np.ndarray, base: float, quadratic: float,
                    rng: np.random.Generator) -> np.ndarray:
    """``depth`` ``(..., h, w)`` with axial noise of sigma ``base + quadratic * z^2``; 0 stays 0."""
    sigma = base + quadratic * depth.astype(np.float64) ** 2
    noisy = depth + sigma * rng.standard_normal(depth.shape)
    return np.where(depth > 0, np.maximum(noisy, 0.0), 0.0).astype(np.float32)


def back_project(depth: np.ndarray, camera: Camera) -> np.ndarray:
    """``(m, 3)`` world points of the ``m`` pixels of ``depth`` ``(h, w)`` with a depth > 0."""
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    local = np.column_stack([(u + 0.5 - camera.cx) * z / camera.fx,
                             (v + 0.5 - camera.cy) * z / camera.fy, z])
    rot, trans = camera.extrinsic[:3, :3], camera.extrinsic[:3, 3]
    return (local - trans) @ rot


def _unit(vectors: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(vectors, axis=1, keepdims=True)
    return vectors / np.maximum(norm, DEGENERATE)


def voxel_downsample(points: np.ndarray, views: np.ndarray, voxel_size: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Mean point ``(k, 3)`` and mean unit viewing direction ``(k, 3)`` of each occupied voxel.

    ``points`` ``(m, 3)``; ``views`` ``(m, 3)`` unit vectors from each point towards the camera
    that saw it. Voxels come out in lexicographic order of their integer coordinates.
    """
    keys = np.floor(points / voxel_size).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((counts.size, 6))
    np.add.at(sums, inverse, np.hstack([points, views]))
    return sums[:, :3] / counts[:, None], _unit(sums[:, 3:])


def _o3d_normals(points: np.ndarray, neighbours: int) -> o3d.geometry.PointCloud:
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=int(neighbours)))
    return cloud


def estimate_normals(points: np.ndarray, neighbours: int = DEFAULT_NEIGHBOURS) -> np.ndarray:
    """Outward unit normals ``(n, 3)`` for a cloud ``points`` ``(n, 3)`` that has none.

    open3d fits a plane to each point's ``neighbours`` nearest points, the normals are
    oriented consistently along a minimum spanning tree of tangent planes, and the whole field
    is then flipped if most normals point towards the cloud's interior (its centroid). Points
    open3d cannot orient (flat, cocircular) are an :class:`InputError` naming no file.
    """
    points = np.asarray(points, dtype=np.float64)
    centred = points - points.mean(axis=0)  # far from the origin, Qhull runs out of precision
    cloud = _o3d_normals(centred, neighbours)
    try:
        cloud.orient_normals_consistent_tangent_plane(int(neighbours))
    except RuntimeError as exc:  # Qhull: coplanar, cocircular or too few points
        code = re.search(r"QH\d+", str(exc))
        raise InputError(None, "cannot estimate normals: the points are degenerate (on a line, "
                               "a plane or a sphere, or too few distinct points; Qhull "
                               f"{code.group(0) if code else type(exc).__name__})") from None
    normals = _unit(np.asarray(cloud.normals))
    outward = np.einsum("ij,ij->i", normals, centred)
    return -normals if np.count_nonzero(outward < 0) > np.count_nonzero(outward > 0) else normals


def resample(points: np.ndarray, normals: np.ndarray, count: int, rng: np.random.Generator
             ) -> tuple[np.ndarray, np.ndarray]:
    """Exactly ``count`` rows of ``points``/``normals`` ``(m, 3)``, chosen by ``rng``.

    With ``m >= count`` a subset without repeats (in the original order); with fewer, every
    point plus ``count - m`` repeats.
    """
    m = len(points)
    if m >= count:
        chosen = np.sort(rng.choice(m, size=count, replace=False))
    else:
        chosen = np.concatenate([np.arange(m), np.sort(rng.choice(m, size=count - m))])
    return points[chosen], normals[chosen]


@dataclass(frozen=True)
class Stitched:
    """A stitched cloud: ``points``/``normals`` ``(count, 3)`` float64 and the number of
    voxel-downsampled points it was resampled from."""

    points: np.ndarray
    normals: np.ndarray
    voxels: int


def stitch(depths: np.ndarray, cameras: Sequence[Camera], table_clearance: float,
           voxel_size: float, neighbours: int, count: int, rng: np.random.Generator) -> Stitched:
    """The stitched cloud of depth images ``depths`` ``(k, h, w)`` taken by ``cameras`` (k).

    Back-project, merge, drop points below ``table_clearance`` (m), voxel-downsample, estimate
    normals from ``neighbours`` neighbours and turn each towards its voxel's cameras, resample
    to ``count`` points with ``rng``.
    """
    clouds, views = [], []
    for depth, camera in zip(depths, cameras):
        world = back_project(depth, camera)
        clouds.append(world)
        views.append(_unit(camera.position - world))
    points, views = np.vstack(clouds), np.vstack(views)
    keep = points[:, 2] >= table_clearance
    points, views = voxel_downsample(points[keep], views[keep], voxel_size)
    if len(points) < neighbours:  # nothing in view (a unit slip?): no normals to fit, no sample
        raise InputError(PARAMS_NAME, f"the cameras see {len(points)} voxels of an object above "
                                      f"generate.table_clearance ({table_clearance:g} m), fewer "
                                      f"than generate.normal_neighbours ({neighbours}): is "
                                      "generate.cameras.distance, voxel_size or the clearance "
                                      "out of scale?")
    normals = _unit(np.asarray(_o3d_normals(points, neighbours).normals))
    normals[np.einsum("ij,ij->i", normals, views) < 0] *= -1.0
    sampled, sampled_normals = resample(points, normals, count, rng)
    return Stitched(sampled, sampled_normals, len(points))


def render_views(mesh: trimesh.Trimesh, cameras: Sequence[Camera], noise_base: float,
                 noise_quadratic: float, rng: np.random.Generator) -> np.ndarray:
    """``(k, h, w)`` float32 noisy depth images of ``mesh`` on the table from ``cameras``."""
    scene = make_scene(mesh, table=True)
    depths = np.stack([render_depth(scene, camera) for camera in cameras])
    return add_depth_noise(depths, noise_base, noise_quadratic, rng)


def surface_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """``(n,)`` unsigned distance (m) of ``points`` ``(n, 3)`` to the surface of ``mesh``."""
    scene = make_scene(mesh, table=False)
    query = o3d.core.Tensor(np.asarray(points, dtype=np.float32))
    return scene.compute_distance(query).numpy().astype(np.float64)
