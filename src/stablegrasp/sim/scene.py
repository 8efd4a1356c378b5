"""One pybullet world of the knock experiment: table top, Franka Panda, the object, ramp and ball.

Choices, fixed before any result was seen (``../shared/design/evaluation.md``):

* **Table.** The table top is pybullet's ``plane.urdf`` at z = 0, the world frame of
  ``docs/data.md``; the Panda stands on it on a fixed base, ``robot_offset`` from the object's
  centre of mass (the object always starts at the same place in the robot's frame).
* **Object.** Its mesh, as given in world coordinates, with the recorded mass, centre of mass and
  inertia (about the centre of mass, world axes; set through the principal axes). A convex mesh
  collides as its convex hull; a non-convex one (volume below ``CONVEX_VOLUME_RATIO`` of its hull)
  as pybullet's V-HACD decomposition, made once per object and written as a multi-object OBJ
  (pybullet loads each ``o`` of it as one convex piece of a compound).
* **Friction.** pybullet multiplies the two bodies' lateral friction: the finger pads carry the
  model's mu and everything else 1, so pad-object friction is mu. Spinning friction combines as
  s_pad * mu_obj + s_obj * mu_pad: the pads carry mu / sqrt(k) and the object 0, so the torsion
  limit is the model's mu / sqrt(k) metres per newton (alpha = 2). ``frictionAnchor`` is on for
  the pads and the object. The pads keep the URDF's contact stiffness and damping. What pybullet
  makes of it is measured by ``benchmarks/probe_torsion.py`` (``probe.torsion_capacity``): a
  pinch resists more torque about its axis than the model's limit (at the defaults 1.2 times on
  a 70 g cylinder, 1.75 on a 100 g box), since the flat pads' contact patch adds its own torsion.
* **Cone friction** (``cone_friction``, pybullet's ``enableConeFriction``; on, pybullet's own
  default): friction limited by a circle of radius mu N, as the model's cone, and spinning
  friction applied. Measured with the probe, it has a defect: below a moment of inertia of about
  1.3e-5 kg m^2 about the grasp axis the pinch stops giving way at all (a 25 g box, 8.4e-6,
  holds 3 N m; the same box at 1.5, 2 and 4 times its inertia gives way at 0.40, 0.35 and
  0.34 N m), with the object still and the arm's torques unchanged. Off, that lock goes, but
  pybullet then ignores spinning friction (the torque at which a pinch gives way no longer
  changes with k) and limits each of the two friction directions separately (a square of
  half-width mu N). Neither setting implements the model's torsion on every object; the
  default keeps the one that follows k.
* **Robot.** pybullet_data's ``franka_panda/panda.urdf`` (its inertias, efforts and finger contact
  stiffness); for trials without pictures its visual meshes are stripped (same physics, a tenth
  of the loading time).
* **Ball and ramp** are built after the carry (``ramp_and_ball``): see ``trial`` for the path.
  The ball is a sphere of ``ball_radius`` with the trial's mass; ball, ramp and table have
  lateral friction 1, no rolling or spinning friction.

Every world is a fresh ``DIRECT`` client; pybullet's C code prints to fd 1, so connecting and
loading run inside :func:`silenced`.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator
from xml.etree import ElementTree

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from stablegrasp.errors import InputError
from stablegrasp.mechanics import StabilityConfig
from stablegrasp.params import PARAMS_NAME, RULES, check_orders, checked_field
from stablegrasp.shapes import HAND_OPENING, mass_properties

#: Below this ratio of mesh volume to hull volume a mesh is non-convex and gets decomposed.
CONVEX_VOLUME_RATIO = 0.995
#: V-HACD voxel count: 4e5 splits the two-hemisphere object into its two domes with about 3.5 %
#: excess volume (5 % at 1e5), in under 2 s.
VHACD_RESOLUTION = 400_000
#: The most vertices pybullet's ``createCollisionShape`` takes in one list (2**17; one more and it
#: fails without saying why).
MAX_SHAPE_VERTICES = 131_072
PANDA_URDF = "franka_panda/panda.urdf"
PLANE_URDF = "plane.urdf"
ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
GRASP_LINK = 11
#: Finger opening per finger at rest, m (half the hand's opening).
FINGER_OPEN = HAND_OPENING / 2
#: The rest pose the null-space IK is pulled towards (elbow up, hand down).
REST_POSE = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785)
#: ``panda_grasptarget`` in the grasp frame: its y closes (grasp X), its z points from the palm to
#: the fingertips (minus grasp Z), so its x is grasp Y. R_link = R_grasp @ LINK_FROM_GRASP.
LINK_FROM_GRASP = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: Where the ball may come from (``knock_side``, its rule in ``params.RULES``; see ``trial``).
KNOCK_SIDES = RULES["simulate.knock_side"].choices
#: The fields that ``label`` gives (read and checked as the labels read them); every other field
#: is ``simulate``'s, with its rule in ``params.RULES``.
_FROM_LABEL = ("mu", "torsion_k", "n_max")


@dataclass(frozen=True)
class SimConfig:
    """Every number of the scene, from ``params.yaml`` (``simulate`` and ``label`` groups)."""

    mu: float = 0.5
    torsion_k: float = 1.0e4
    n_max: float = 20.0
    time_step: float = 1.0 / 240.0
    robot_offset: tuple[float, float] = (-0.5, 0.0)
    carry_height: float = 0.3
    approach_distance: float = 0.06
    retreat_step: float = 0.0025
    max_retreat: float = 0.02
    approach_time: float = 0.3
    close_time: float = 0.4
    carry_time: float = 1.0
    settle_time: float = 0.3
    ball_radius: float = 0.015
    drop_height: float = 0.04
    incline_deg: float = 20.0
    run_length: float = 0.04
    ramp_gap: float = 0.005
    aim_along_axis: float = 0.005
    aim_below: float = 0.01
    knock_side: str = "away"
    roll_timeout: float = 1.5
    observe_time: float = 0.5
    slip_tolerance: float = 0.01
    turn_tolerance_deg: float = 10.0
    cone_friction: bool = True
    mass_bounds: tuple[float, float] = (0.0, 2.0)
    tolerance: float = 0.02

    def __post_init__(self) -> None:
        """Every ``simulate`` value checked by its rule ``simulate.<field>`` and held as
        ``params.checked_field`` gives it, and those of ``params.ORDERS`` in order (a bad one is
        one line naming params.yaml)."""
        for name in self.__dataclass_fields__:
            if name not in _FROM_LABEL:
                object.__setattr__(self, name, checked_field(f"simulate.{name}",
                                                             getattr(self, name)))
        check_orders({f"simulate.{name}": getattr(self, name)
                      for name in self.__dataclass_fields__}, PARAMS_NAME)

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> "SimConfig":
        """The config of ``params.yaml``'s ``simulate`` group, with mu, k and N_max of ``label``
        (read and checked as the labels read them).

        Keys of ``simulate`` that are not scene numbers (objects_per_shape, n_jobs, ...) belong
        to the stage and are skipped here.
        """
        sim = params.get("simulate") or {}
        kwargs = {k: v for k, v in sim.items() if k in cls.__dataclass_fields__}
        stability = StabilityConfig.from_params(params.get("label") or {})
        kwargs.update({k: getattr(stability, k) for k in _FROM_LABEL})
        return cls(**kwargs)

    @property
    def pad_spinning(self) -> float:
        """The pads' spinning friction, m: mu / sqrt(k), the model's torsion limit per newton."""
        return self.mu / np.sqrt(self.torsion_k)


@dataclass(frozen=True)
class SimObject:
    """A rigid object: ``vertices`` (n, 3) and ``faces`` (m, 3) in the world frame, ``mass`` kg,
    ``center_of_mass`` (3,), ``inertia`` (3, 3) about it in world axes, ``hulls`` the convex pieces
    (each (k, 3) world vertices) it collides as."""

    vertices: np.ndarray
    faces: np.ndarray
    mass: float
    center_of_mass: np.ndarray
    inertia: np.ndarray
    hulls: tuple[np.ndarray, ...]

    @classmethod
    def from_mesh(cls, mesh: trimesh.Trimesh, mass: float) -> "SimObject":
        """Uniform density at ``mass`` kg; a non-convex mesh is decomposed with V-HACD."""
        props = mass_properties(mesh, mass / mesh.volume)
        return cls.from_record(mesh, props)

    @classmethod
    def from_record(cls, mesh: trimesh.Trimesh, meta: dict[str, Any]) -> "SimObject":
        """The mesh with the ``mass``, ``center_of_mass`` and ``inertia`` the pipeline recorded
        (``meta.json`` of ``docs/data.md``)."""
        return cls(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64),
                   float(meta["mass"]), np.asarray(meta["center_of_mass"], dtype=np.float64),
                   np.asarray(meta["inertia"], dtype=np.float64).reshape(3, 3), convex_pieces(mesh))

    @property
    def convex(self) -> bool:
        return len(self.hulls) == 1


def box_mesh(size: np.ndarray, center: np.ndarray) -> trimesh.Trimesh:
    """An axis-aligned box of ``size`` (3,) m centred at ``center`` (3,)."""
    return trimesh.creation.box(extents=np.asarray(size, dtype=np.float64)).apply_translation(center)


def convex_pieces(mesh: trimesh.Trimesh) -> tuple[np.ndarray, ...]:
    """The convex pieces ``mesh`` collides as: its hull, or V-HACD's hulls, each (k, 3).

    When V-HACD finds one piece only (a nearly convex object) the exact hull is used instead:
    V-HACD's single piece is voxelised and a little larger.
    """
    hull = mesh.convex_hull
    if mesh.volume >= CONVEX_VOLUME_RATIO * hull.volume:
        if len(hull.vertices) > MAX_SHAPE_VERTICES:
            raise InputError(None, f"its convex hull has {len(hull.vertices)} vertices, more than "
                                   f"the {MAX_SHAPE_VERTICES} pybullet takes for one collision "
                                   "shape: simplify the mesh")
        return (np.asarray(hull.vertices, dtype=np.float64),)
    import pybullet as p

    with tempfile.TemporaryDirectory() as tmp, silenced():
        src, dst, log = (os.path.join(tmp, n) for n in ("in.obj", "out.obj", "log.txt"))
        mesh.export(src)
        client = p.connect(p.DIRECT)
        try:
            p.vhacd(src, dst, log, resolution=VHACD_RESOLUTION, physicsClientId=client)
        finally:
            p.disconnect(client)
        pieces = _read_pieces(dst)
    return pieces if len(pieces) > 1 else (np.asarray(hull.vertices, dtype=np.float64),)


def _read_pieces(path: str) -> tuple[np.ndarray, ...]:
    """The vertices (k, 3) of each object (``o`` line) of an OBJ file, as V-HACD writes them."""
    pieces: list[list[list[float]]] = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        if line.startswith("o "):
            pieces.append([])
        elif line.startswith("v ") and pieces:
            pieces[-1].append([float(v) for v in line.split()[1:4]])
    return tuple(np.asarray(piece, dtype=np.float64) for piece in pieces if len(piece) >= 4)


@contextlib.contextmanager
def silenced(fd: int = 1) -> Iterator[None]:
    """Send file descriptor ``fd`` to /dev/null for the duration: 1, where pybullet's C code
    prints; 2, where its import prints its build time."""
    stream = sys.stdout if fd == 1 else sys.stderr
    stream.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        stream.flush()
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


@dataclass
class World:
    """Ids of one live pybullet world: ``client``, ``robot``, ``plane``, ``obj`` bodies, and what
    is read of them once: ``efforts`` (7,) N·m, the arm joints' effort limits; ``lower``,
    ``upper`` (7,) rad, their limits; ``inertial`` (4,), the quaternion of the object's inertial
    frame in its base frame."""

    client: int
    robot: int
    plane: int
    obj: int
    base: np.ndarray
    tmpdir: tempfile.TemporaryDirectory
    efforts: tuple[float, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    inertial: tuple[float, ...]

    def close(self) -> None:
        import pybullet as p

        p.disconnect(self.client)
        self.tmpdir.cleanup()

    def object_pose(self) -> np.ndarray:
        """The object's pose (4, 4): origin at its centre of mass, axes the world's at the start.

        pybullet reports the base's inertial (principal-axes) frame; this undoes that rotation.
        """
        import pybullet as p

        pos, quat = p.getBasePositionAndOrientation(self.obj, physicsClientId=self.client)
        pose = np.eye(4)
        pose[:3, :3] = (Rotation.from_quat(quat) * Rotation.from_quat(self.inertial).inv()).as_matrix()
        pose[:3, 3] = pos
        return pose


@functools.lru_cache(maxsize=1)
def _panda_without_visuals() -> tuple[tempfile.TemporaryDirectory, str]:
    """The Panda's URDF without its visual meshes (its collision meshes by absolute path), in a
    directory that lives as long as the process. Loading it takes a tenth of the full URDF's time
    and simulates identically: visuals take no part in the physics."""
    import pybullet_data

    source = Path(pybullet_data.getDataPath()) / PANDA_URDF
    tree = ElementTree.parse(source)
    for link in tree.getroot().iter("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
    text = ElementTree.tostring(tree.getroot(), encoding="unicode")
    directory = tempfile.TemporaryDirectory(prefix="stablegrasp-panda-")
    path = os.path.join(directory.name, "panda_collision.urdf")
    Path(path).write_text(text.replace("package://meshes/", f"{source.parent}/meshes/"), encoding="utf-8")
    return directory, path


def build_world(obj: SimObject, config: SimConfig, visual: bool = False) -> World:
    """A fresh DIRECT world with the table, the Panda (fingers open, geared) and ``obj`` at rest.

    ``visual``: load the robot's and the object's visual meshes too (for pictures only).
    """
    import pybullet as p
    import pybullet_data

    tmpdir = tempfile.TemporaryDirectory()
    with silenced():
        client = p.connect(p.DIRECT)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=client)
        p.setTimeStep(config.time_step, physicsClientId=client)
        p.setPhysicsEngineParameter(enableConeFriction=int(config.cone_friction),
                                    physicsClientId=client)
        plane = p.loadURDF(PLANE_URDF, physicsClientId=client)
        base = np.array([obj.center_of_mass[0] + config.robot_offset[0],
                         obj.center_of_mass[1] + config.robot_offset[1], 0.0])
        urdf = PANDA_URDF if visual else _panda_without_visuals()[1]
        robot = p.loadURDF(urdf, base.tolist(), useFixedBase=True,
                           flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
        body = _object_body(obj, tmpdir.name, client, visual)
    for joint, q in zip(ARM_JOINTS, REST_POSE):
        p.resetJointState(robot, joint, q, physicsClientId=client)
    for joint in FINGER_JOINTS:
        p.resetJointState(robot, joint, FINGER_OPEN, physicsClientId=client)
        p.changeDynamics(robot, joint, lateralFriction=config.mu, spinningFriction=config.pad_spinning,
                         rollingFriction=0.0, frictionAnchor=1, physicsClientId=client)
    gear = p.createConstraint(robot, FINGER_JOINTS[0], robot, FINGER_JOINTS[1], p.JOINT_GEAR,
                              [1, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=client)
    p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50, physicsClientId=client)
    joints = [p.getJointInfo(robot, joint, physicsClientId=client) for joint in ARM_JOINTS]
    return World(client, robot, plane, body, base, tmpdir,
                 efforts=tuple(info[10] for info in joints), lower=tuple(info[8] for info in joints),
                 upper=tuple(info[9] for info in joints),
                 inertial=tuple(p.getDynamicsInfo(body, -1, physicsClientId=client)[4]))


@functools.lru_cache(maxsize=64)
def _vertex_list(data: bytes) -> list[list[float]]:
    """The vertices (k, 3) packed in ``data`` as the list pybullet takes, the same list object for
    the same vertices: pybullet's ``createCollisionShape`` keeps a reference to the list it is
    given, and to each of its vertices, after the world is closed (half a megabyte a world for a
    sphere's hull of 2 562 vertices, until joblib restarted the worker); one list per hull and
    process keeps it to once."""
    return np.frombuffer(data, dtype=np.float64).reshape(-1, 3).tolist()


def _object_body(obj: SimObject, tmp: str, client: int, visual: bool) -> int:
    import pybullet as p

    com = obj.center_of_mass
    if obj.convex:
        vertices = _vertex_list((obj.hulls[0] - com).tobytes())
        col = p.createCollisionShape(p.GEOM_MESH, vertices=vertices, physicsClientId=client)
    else:
        path = os.path.join(tmp, "pieces.obj")
        _write_pieces(path, [h - com for h in obj.hulls])
        col = p.createCollisionShape(p.GEOM_MESH, fileName=path, physicsClientId=client)
    vis = -1
    if visual:
        vis = p.createVisualShape(p.GEOM_MESH, vertices=(obj.vertices - com).tolist(),
                                  indices=obj.faces.reshape(-1).tolist(),
                                  rgbaColor=[0.85, 0.45, 0.2, 1], physicsClientId=client)
    moments, axes = np.linalg.eigh(obj.inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    body = p.createMultiBody(obj.mass, col, vis, com.tolist(),
                             baseInertialFramePosition=[0, 0, 0],
                             baseInertialFrameOrientation=Rotation.from_matrix(axes).as_quat().tolist(),
                             physicsClientId=client)
    p.changeDynamics(body, -1, localInertiaDiagonal=np.maximum(moments, 1e-9).tolist(),
                     lateralFriction=1.0, spinningFriction=0.0, rollingFriction=0.0,
                     frictionAnchor=1, physicsClientId=client)
    return body


def _write_pieces(path: str, pieces: list[np.ndarray]) -> None:
    lines, offset = [], 1
    for i, verts in enumerate(pieces):
        hull = trimesh.convex.convex_hull(verts)
        lines.append(f"o piece_{i}")
        lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in hull.vertices]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in hull.faces]
        offset += len(hull.vertices)
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def ramp_and_ball(world: World, aim: np.ndarray, direction: np.ndarray, end: float, mass: float,
                  config: SimConfig) -> int:
    """Build the static ramp and the ball at rest on it; returns the ball's id.

    The ball's centre is to travel along ``aim + t * direction`` (t decreasing: the ball comes from
    the ``+direction`` side, ``aim`` (3,), ``direction`` (3,) horizontal unit). The flat run ends
    ``end`` m along ``direction`` from ``aim``, runs ``run_length`` outwards, then the incline rises
    ``drop_height`` at ``incline_deg``; the ball starts touching the incline at its top.
    """
    import pybullet as p

    c = world.client
    r = config.ball_radius
    u = np.asarray(direction, dtype=np.float64)
    up = np.array([0.0, 0.0, 1.0])
    side = np.cross(up, u)
    thick, half_width = 0.005, 0.02
    surface = aim - r * up
    run_centre = surface + (end + config.run_length / 2) * u - thick * up
    run_rot = np.column_stack([u, side, up])
    alpha = np.radians(config.incline_deg)
    length = config.drop_height / np.sin(alpha)
    foot = surface + (end + config.run_length) * u
    slope = np.cos(alpha) * u + np.sin(alpha) * up
    normal = np.cross(slope, side)
    if normal[2] < 0:
        normal = -normal
    incline_centre = foot + slope * length / 2 - normal * thick
    incline_rot = np.column_stack([slope, side, normal])
    col = p.createCollisionShapeArray(
        [p.GEOM_BOX, p.GEOM_BOX],
        halfExtents=[[config.run_length / 2, half_width, thick], [length / 2, half_width, thick]],
        collisionFramePositions=[run_centre.tolist(), incline_centre.tolist()],
        collisionFrameOrientations=[Rotation.from_matrix(run_rot).as_quat().tolist(),
                                    Rotation.from_matrix(incline_rot).as_quat().tolist()],
        physicsClientId=c)
    ramp = p.createMultiBody(0.0, col, -1, [0, 0, 0], physicsClientId=c)
    p.changeDynamics(ramp, -1, lateralFriction=1.0, physicsClientId=c)
    start = foot + slope * (length - r) + normal * r
    ball_col = p.createCollisionShape(p.GEOM_SPHERE, radius=r, physicsClientId=c)
    ball_vis = p.createVisualShape(p.GEOM_SPHERE, radius=r, rgbaColor=[0.2, 0.3, 0.9, 1],
                                   physicsClientId=c)
    ball = p.createMultiBody(mass, ball_col, ball_vis, start.tolist(), physicsClientId=c)
    p.changeDynamics(ball, -1, lateralFriction=1.0, rollingFriction=0.0, spinningFriction=0.0,
                     physicsClientId=c)
    return ball
