"""The PyBullet push world: a table, one object, a round pusher, obstacles.

It implements the :class:`pokeplan.worlds.base.World` protocol (observe,
execute, reset, close) and offers more: ``execute`` returns a
:class:`PushResult`, ``push((s, beta, d))`` pushes by an object-frame control,
``push_controlled(start, controller, duration_s)`` moves the pusher under
closed-loop velocity control and records the object's path, ``render()``
draws the table. The table is an infinite plane by default;
``WorldConfig(table_edge=True)`` makes it a slab of ``table_x`` x ``table_y``
that an object falls off when its centre of mass passes the edge (the
factory :func:`table_edge_world`).

World frame: x-y on the table surface (z = 0 is the table top), meters and
radians. Object poses are SE(2) poses ``(x, y, theta)`` of the object frame
(the footprint's geometric centre, see :mod:`pokeplan.objects`), not of the
centre of mass PyBullet tracks: :meth:`PushWorld.observe` subtracts the
rotated COM offset.

The pusher is a vertical capsule (a rounded cylinder) held by a fixed
constraint whose target moves at a constant, slow speed (quasi-static). The
pusher never collides with the table.

Settings that change push outcomes by millimetres (time step, solver
iterations, speed) live in :class:`WorldConfig` and nowhere else.

PyBullet's pyramid friction model makes friction depend on the object's
world yaw (bullet3 issue 2590); ``WorldConfig.friction_model = "cone"`` turns
on Bullet's cone friction, which ``experiments/bench_friction_yaw.py``
measures against the default.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from .. import se2
from .. import validate
from ..errors import InvalidArgument, InvalidArgumentType, MissingDependency, PokeplanError
from ..validate import integer, number
from ..objects import ObjectSpec
from .base import ControlledPushResult, ObjectLost

__all__ = ["WorldConfig", "PushResult", "PushWorld", "MAX_PUSH_LENGTH", "ControlledPushResult",
           "MAX_CONTROLLED_DURATION", "MAX_CONTROLLED_SPEED"]

MAX_PUSH_LENGTH = 1.0  # m: the longest stroke one push may make
MAX_CONTROLLED_DURATION = 60.0  # s: the longest push under closed-loop control
MAX_CONTROLLED_SPEED = 1.0  # m/s: a controller asking for more is a unit mistake
_MAX_TARGET_LEAD = 0.005  # m: how far the pusher's target may run ahead of the pusher (no wind-up when blocked)


@dataclass(frozen=True)
class WorldConfig:
    """Simulation settings (SI units). Frozen: results depend on every field."""

    time_step: float = 1.0 / 240.0
    solver_iterations: int = 20
    push_speed: float = 0.05  # m/s, pusher speed along the stroke
    pusher_radius: float = 0.01  # m
    pusher_length: float = 0.03  # m, cylindrical part of the capsule
    pusher_friction: float = 0.3  # pusher-object Coulomb coefficient
    pusher_max_force: float = 200.0  # N, constraint force limit
    clearance: float = 0.005  # m, pre-push point before the contact centre
    approach_margin: float = 0.001  # m before contact where the approach slows to push_speed
    transit_speed_factor: float = 4.0  # approach and retreat run this many times faster
    settle_quiet_steps: int = 10
    settle_max_steps: int = 240
    settle_linear_speed: float = 1e-3  # m/s
    settle_angular_speed: float = 1e-2  # rad/s
    tip_angle: float = 0.3  # rad of roll/pitch that counts as tipped over
    table_x: tuple[float, float] = (-0.5, 0.5)
    table_y: tuple[float, float] = (-0.4, 0.4)
    friction_model: str = "cone"  # "cone" (near isotropic) or "pyramid" (Bullet default, yaw dependent)
    table_edge: bool = False  # True: the table is a slab of table_x x table_y an object can fall off

    def __post_init__(self):
        if self.friction_model not in ("pyramid", "cone"):
            raise InvalidArgument(f"friction_model must be 'pyramid' or 'cone', got {self.friction_model!r:.30}")
        for key, low, high in (("time_step", 1e-5, 0.1), ("push_speed", 1e-4, 10.0), ("pusher_radius", 1e-3, 0.1),
                               ("pusher_length", 1e-3, 1.0), ("pusher_friction", 0.0, 10.0),
                               ("pusher_max_force", 1e-3, 1e6), ("clearance", 0.0, 0.1),
                               ("approach_margin", 0.0, 0.1), ("transit_speed_factor", 1.0, 100.0),
                               ("settle_linear_speed", 0.0, 1.0), ("settle_angular_speed", 0.0, 10.0),
                               ("tip_angle", 0.0, math.pi / 2)):
            number(getattr(self, key), key, low, high)
        for key, low, high in (("solver_iterations", 1, 10_000), ("settle_quiet_steps", 1, 100_000),
                               ("settle_max_steps", 1, 1_000_000)):
            integer(getattr(self, key), key, low, high)
        if not isinstance(self.table_edge, bool):
            raise InvalidArgumentType(f"table_edge must be True or False, got {self.table_edge!r:.20}")
        for key in ("table_x", "table_y"):
            v = getattr(self, key)
            if not (isinstance(v, (tuple, list)) and len(v) == 2):
                raise InvalidArgumentType(f"{key} must be (min, max) in meters, got {v!r:.40}")
            lo, hi = number(v[0], f"{key}[0]", -100.0, 100.0), number(v[1], f"{key}[1]", -100.0, 100.0)
            if not lo < hi:
                raise InvalidArgument(f"{key} must be (min, max) with min < max, got {v!r:.40}")


@dataclass(frozen=True)
class PushResult:
    """Outcome of one push.

    Attributes:
        pose_before, pose_after: object poses (3,) in the world frame.
        displacement: ``relative(pose_before, pose_after)``, the SE(2)
            displacement in the object frame before the push.
        contact_steps: simulation steps with pusher-object contact.
        tipped: the object's roll or pitch passed ``tip_angle``.
        off_table: the object's centre left the table's x-y extent or fell.
        settle_steps: steps spent waiting for the object to stop.
        max_penetration: deepest pusher-object penetration seen (m).
    """

    pose_before: np.ndarray
    pose_after: np.ndarray
    displacement: np.ndarray
    contact_steps: int
    tipped: bool
    off_table: bool
    settle_steps: int
    max_penetration: float = 0.0

    @property
    def no_contact(self) -> bool:
        """The pusher never touched the object."""
        return self.contact_steps == 0

    @property
    def ok(self) -> bool:
        """Nothing unexpected happened."""
        return not (self.tipped or self.off_table or self.no_contact)

    def problems(self) -> list[str]:
        out = []
        if self.tipped:
            out.append("tipped")
        if self.off_table:
            out.append("off_table")
        if self.no_contact:
            out.append("no_contact")
        return out


def _flush_c_stdout():
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - no libc symbols (not Linux/macOS)
        pass


def _pybullet():
    """Import pybullet without the "pybullet build time" banner it prints at import."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            try:
                import pybullet
            except ImportError:  # pragma: no cover - a hard dependency, but say so clearly
                raise MissingDependency("the PyBullet world needs the 'pybullet' package") from None
            finally:
                _flush_c_stdout()  # the banner sits in C's stdio buffer until flushed
    finally:
        for fd, orig in zip(saved, (1, 2)):
            os.dup2(fd, orig)
            os.close(fd)
    return pybullet


def require_display():
    """Raise PokeplanError when PyBullet's window cannot open (it would exit the process)."""
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        raise PokeplanError("--gui needs a display, and DISPLAY is not set (run without --gui, or under xvfb-run)")


class PushWorld:
    """One PyBullet client holding the table, the object and the pusher.

    Args:
        spec: the object to push.
        config: simulation settings.
        gui: open PyBullet's window instead of DIRECT mode.
        start_pose: initial object pose (3,); defaults to the origin.

    Use as a context manager or call :meth:`close`. Each instance owns its
    own physics client, so several worlds can live in one process.
    """

    def __init__(self, spec: ObjectSpec, config: WorldConfig | None = None, gui: bool = False,
                 start_pose=(0.0, 0.0, 0.0)):
        from ..objects import load_object

        spec = load_object(spec)
        if config is not None and not isinstance(config, WorldConfig):
            raise InvalidArgumentType(f"config must be a WorldConfig, got {type(config).__name__}")
        start_pose = validate.pose(start_pose, "start_pose")
        if gui:
            require_display()
        self.p = _pybullet()
        self.spec = spec
        self.config = config or WorldConfig()
        self.gui = gui
        self.client = self.p.connect(self.p.GUI if gui else self.p.DIRECT)
        if self.client < 0:
            raise PokeplanError("could not start PyBullet" + (" with a GUI (is there a display?)" if gui else ""))
        self.obstacle_ids: list[int] = []
        self.last_result: PushResult | None = None
        self._build()
        self.reset_object(start_pose)

    # --- construction ----------------------------------------------------------
    def _build(self):
        p, c, cfg = self.p, self.client, self.config
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(
            fixedTimeStep=cfg.time_step,
            numSolverIterations=cfg.solver_iterations,
            enableConeFriction=1 if cfg.friction_model == "cone" else 0,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        if self.gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=c)
            p.resetDebugVisualizerCamera(0.6, 0, -70, [0, 0, 0], physicsClientId=c)
        if cfg.table_edge:  # a 5 cm slab whose top is z = 0: an object whose centre of mass passes its edge falls
            (x0, x1), (y0, y1) = cfg.table_x, cfg.table_y
            slab = p.createCollisionShape(p.GEOM_BOX, halfExtents=[(x1 - x0) / 2, (y1 - y0) / 2, 0.025],
                                          physicsClientId=c)
            self.table_id = p.createMultiBody(0, slab, basePosition=[(x0 + x1) / 2, (y0 + y1) / 2, -0.025],
                                              physicsClientId=c)
        else:
            plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
            self.table_id = p.createMultiBody(0, plane, physicsClientId=c)
        p.changeDynamics(self.table_id, -1, lateralFriction=self.spec.friction, physicsClientId=c)
        self.object_id = self._make_object()
        self.pusher_id, self.pusher_cid = self._make_pusher()

    def _make_object(self) -> int:
        p, c, spec = self.p, self.client, self.spec
        h = spec.height
        if spec.shape == "box":
            lo, hi = spec.contour.vertices.min(axis=0), spec.contour.vertices.max(axis=0)
            half = [(hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, h / 2]
            shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        else:
            if spec.mesh_vertices is not None:
                verts = spec.mesh_vertices - np.array([0.0, 0.0, h / 2])
            else:
                v2 = spec.contour.vertices
                verts = np.vstack([np.column_stack([v2, np.full(len(v2), -h / 2)]),
                                   np.column_stack([v2, np.full(len(v2), h / 2)])])
            shape = p.createCollisionShape(p.GEOM_MESH, vertices=verts.tolist(), physicsClientId=c)
        com = [spec.com_offset[0], spec.com_offset[1], 0.0]
        body = p.createMultiBody(
            baseMass=spec.mass,
            baseCollisionShapeIndex=shape,
            basePosition=[0, 0, h / 2],
            baseInertialFramePosition=com,
            physicsClientId=c,
        )
        # Bullet multiplies the two bodies' coefficients: the table carries the
        # object's value, the pusher its own, the object 1.0.
        p.changeDynamics(body, -1, lateralFriction=1.0, spinningFriction=0.0, rollingFriction=0.0,
                         linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        p.changeVisualShape(body, -1, rgbaColor=[0.85, 0.45, 0.1, 1], physicsClientId=c)
        return body

    def _make_pusher(self):
        p, c, cfg = self.p, self.client, self.config
        shape = p.createCollisionShape(p.GEOM_CAPSULE, radius=cfg.pusher_radius, height=cfg.pusher_length,
                                       physicsClientId=c)
        self._pusher_z = max(self.spec.height / 2, cfg.pusher_length / 2 + cfg.pusher_radius + 0.002)
        self._park = [0.0, 0.0, 1.0]
        body = p.createMultiBody(baseMass=0.5, baseCollisionShapeIndex=shape, basePosition=self._park,
                                 physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=cfg.pusher_friction, physicsClientId=c)
        p.setCollisionFilterPair(body, self.table_id, -1, -1, 0, physicsClientId=c)
        cid = p.createConstraint(body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], self._park,
                                 physicsClientId=c)
        p.changeConstraint(cid, self._park, maxForce=cfg.pusher_max_force, physicsClientId=c)
        p.changeVisualShape(body, -1, rgbaColor=[0.2, 0.2, 0.8, 1], physicsClientId=c)
        return body, cid

    # --- obstacles (static bodies) --------------------------------------------
    def add_box_obstacle(self, center, size, yaw: float = 0.0, height: float = 0.1) -> int:
        """A static box: ``center`` (x, y), ``size`` (x, y extents) in m, ``yaw`` rad."""
        p, c = self.p, self.client
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[size[0] / 2, size[1] / 2, height / 2],
                                       physicsClientId=c)
        q = p.getQuaternionFromEuler([0, 0, yaw])
        return self._add_static(shape, [center[0], center[1], height / 2], q)

    def add_cylinder_obstacle(self, center, radius: float, height: float = 0.1) -> int:
        p, c = self.p, self.client
        shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=c)
        return self._add_static(shape, [center[0], center[1], height / 2], [0, 0, 0, 1])

    def add_polygon_obstacle(self, points, height: float = 0.1) -> int:
        """A static convex prism with world-frame footprint ``points`` (M, 2)."""
        p, c = self.p, self.client
        v2 = np.asarray(points, dtype=float)
        verts = np.vstack([np.column_stack([v2, np.zeros(len(v2))]),
                           np.column_stack([v2, np.full(len(v2), height)])])
        shape = p.createCollisionShape(p.GEOM_MESH, vertices=verts.tolist(), physicsClientId=c)
        return self._add_static(shape, [0, 0, 0], [0, 0, 0, 1])

    def _add_static(self, shape, pos, quat) -> int:
        p, c = self.p, self.client
        body = p.createMultiBody(0, shape, basePosition=pos, baseOrientation=quat, physicsClientId=c)
        p.changeVisualShape(body, -1, rgbaColor=[0.5, 0.5, 0.5, 1], physicsClientId=c)
        p.setCollisionFilterPair(body, self.table_id, -1, -1, 0, physicsClientId=c)
        self.obstacle_ids.append(body)
        return body

    # --- state -------------------------------------------------------------------
    def reset_object(self, pose) -> np.ndarray:
        """Place the object flat at SE(2) ``pose``, at rest; returns the settled pose."""
        p, c = self.p, self.client
        x, y, th = (float(v) for v in pose)
        off = se2.rotate(np.array(self.spec.com_offset), th)
        q = p.getQuaternionFromEuler([0, 0, th])
        p.resetBasePositionAndOrientation(self.object_id, [x + off[0], y + off[1], self.spec.height / 2 + 1e-4],
                                          q, physicsClientId=c)
        p.resetBaseVelocity(self.object_id, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        self._park_pusher()
        self._settle()
        return self.observe()

    def observe(self) -> np.ndarray:
        """The object's SE(2) pose (3,) in the world: geometric centre and yaw."""
        pos, quat = self.p.getBasePositionAndOrientation(self.object_id, physicsClientId=self.client)
        rot = np.array(self.p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        centre = np.asarray(pos) - rot @ np.array([self.spec.com_offset[0], self.spec.com_offset[1], 0.0])
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        return np.array([centre[0], centre[1], yaw])

    def _height_and_tilt(self):
        pos, quat = self.p.getBasePositionAndOrientation(self.object_id, physicsClientId=self.client)
        qx, qy = quat[0], quat[1]
        up_z = 1.0 - 2.0 * (qx * qx + qy * qy)  # z component of the object's z axis
        return pos[2], math.acos(max(-1.0, min(1.0, up_z)))

    def _park_pusher(self):
        p, c = self.p, self.client
        p.resetBasePositionAndOrientation(self.pusher_id, self._park, [0, 0, 0, 1], physicsClientId=c)
        p.resetBaseVelocity(self.pusher_id, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        p.changeConstraint(self.pusher_cid, self._park, maxForce=self.config.pusher_max_force, physicsClientId=c)

    def _step(self):
        self.p.stepSimulation(physicsClientId=self.client)
        if self.gui:
            time.sleep(self.config.time_step)

    def _settle(self) -> int:
        p, c, cfg = self.p, self.client, self.config
        quiet = 0
        for i in range(cfg.settle_max_steps):
            self._step()
            lin, ang = p.getBaseVelocity(self.object_id, physicsClientId=c)
            if math.hypot(*lin) < cfg.settle_linear_speed and math.hypot(*ang) < cfg.settle_angular_speed:
                quiet += 1
                if quiet >= cfg.settle_quiet_steps:
                    return i + 1
            else:
                quiet = 0
        return cfg.settle_max_steps

    # --- pushing -------------------------------------------------------------------
    def push(self, control) -> PushResult:
        """Execute one push given as an object-frame control ``(s, beta, d)``.

        Approach: the pusher is placed at the pre-push point (collision-free for
        a convex object). Push: it moves along the push direction through the
        clearance and then ``d`` meters at ``push_speed``. Retreat: it backs off
        by the clearance and is parked above the table. Then the object settles.
        """
        try:
            c = np.asarray(control, dtype=float).reshape(3)
        except (TypeError, ValueError):
            raise InvalidArgumentType(f"control must be (s, beta, d), three numbers, got {control!r:.40}") from None
        if not np.all(np.isfinite(c)) or not 0.0 < c[2] <= MAX_PUSH_LENGTH:
            raise InvalidArgument(f"control must be finite with 0 < d <= {MAX_PUSH_LENGTH:g} m, got {c.tolist()}")
        control = c
        before = self.observe()
        st = self.spec.stroke(before, np.atleast_2d(control), self.config.pusher_radius, self.config.clearance)
        start = st.prepush[0]
        u = st.direction[0]
        length = self.config.clearance + float(np.atleast_2d(control)[0, 2])
        return self._execute_line(before, start, u, length)

    def execute(self, push) -> PushResult:
        """Execute a :class:`pokeplan.objects.Push` along its world-frame stroke (pre-push point to
        the end of the stroke), as the World protocol asks: raises ObjectLost when the object tipped
        over or left the table. Returns the :class:`PushResult` (also kept as ``last_result``)."""
        res = self.push_world(push.prepush_world, push.end_world)
        self.last_result = res
        if res.tipped or res.off_table:
            raise ObjectLost(f"the object {'tipped over' if res.tipped else 'left the table'} "
                             f"at ({res.pose_after[0]:+.3f}, {res.pose_after[1]:+.3f})")
        return res

    def reset(self, pose) -> None:
        """Put the object flat at SE(2) ``pose``, at rest (the World protocol's reset)."""
        self.reset_object(pose)

    def add_scene(self, scene) -> list[int]:
        """Add a :class:`pokeplan.scene.Scene`'s obstacles as static bodies; returns their ids."""
        ids = []
        for o in scene.obstacles:
            if o.kind == "box":
                ids.append(self.add_box_obstacle(o.center, o.size, o.yaw, o.height))
            elif o.kind == "cylinder":
                ids.append(self.add_cylinder_obstacle(o.center, o.radius, o.height))
            else:
                ids.append(self.add_polygon_obstacle(o.footprint, o.height))
        return ids

    def push_world(self, start_world, end_world) -> PushResult:
        """Push along a world-frame line: pusher centre from ``start_world`` to ``end_world`` (x, y)."""
        before = self.observe()
        try:
            a, b = np.asarray(start_world, float).reshape(2), np.asarray(end_world, float).reshape(2)
        except (TypeError, ValueError):
            raise InvalidArgumentType("a push's start and end must be points (x, y) in meters") from None
        length = float(np.hypot(*(b - a)))
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and 0 < length <= MAX_PUSH_LENGTH + 0.1):
            raise InvalidArgument(f"a push needs finite, distinct start and end points at most "
                                  f"{MAX_PUSH_LENGTH + 0.1:g} m apart, got {a.tolist()} -> {b.tolist()}")
        return self._execute_line(before, a, (b - a) / length, length)

    def push_controlled(self, start_world, controller, duration_s: float, dt: float = 1.0 / 30.0
                        ) -> ControlledPushResult:
        """Push under closed-loop velocity control (the :class:`~pokeplan.worlds.base.ControlledPushing`
        extra of the World protocol).

        The pusher is placed at ``start_world`` (x, y), which must be clear of the object by
        more than the pusher's radius. Every control step of ``dt`` seconds (rounded to a whole
        number of physics steps) ``controller(pose (3,), pusher (2,), t)`` gets the observed
        object pose and pusher centre and returns the pusher's world-frame velocity (2,) in m/s;
        the pusher's target moves at that velocity through the step (it never runs more than
        5 mm ahead of the pusher, so a blocked pusher does not wind up). After ``duration_s``
        seconds, or as soon as the object tips over or leaves the table, the pusher backs off
        by the clearance, is parked and the object settles. Returns a
        :class:`ControlledPushResult` with the object's and the pusher's paths.
        """
        p, c, cfg = self.p, self.client, self.config
        if not callable(controller):
            raise InvalidArgumentType(f"controller must be callable (pose, pusher, t) -> velocity, got "
                                      f"{type(controller).__name__}")
        duration_s = number(duration_s, "duration_s", 0.0, MAX_CONTROLLED_DURATION, low_open=True, unit="s")
        dt = number(dt, "dt", cfg.time_step * 0.5, 1.0, unit="s")
        try:
            a = np.asarray(start_world, float).reshape(2)
        except (TypeError, ValueError):
            raise InvalidArgumentType(f"start_world must be a point (x, y) in meters, got {start_world!r:.40}") from None
        if not np.all(np.isfinite(a)):
            raise InvalidArgument(f"start_world must be finite, got {a.tolist()}")
        before = self.observe()
        local = se2.transform_points(se2.inverse(before), a[None])
        if self.spec.contour.contains(local)[0] or self.spec.contour.boundary_distance(local)[0] <= cfg.pusher_radius:
            raise InvalidArgument(f"start_world {a.round(4).tolist()} is within the pusher's radius of the object; "
                                  "start the pusher clear of it")
        sub = max(1, int(round(dt / cfg.time_step)))
        n_ctrl = max(1, int(math.ceil(duration_s / (sub * cfg.time_step) - 1e-9)))
        z = self._pusher_z
        p.resetBasePositionAndOrientation(self.pusher_id, [a[0], a[1], z], [0, 0, 0, 1], physicsClientId=c)
        p.resetBaseVelocity(self.pusher_id, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        p.changeConstraint(self.pusher_cid, [a[0], a[1], z], maxForce=cfg.pusher_max_force, physicsClientId=c)
        target = a.copy()
        times, poses, pushers, commands = [0.0], [before], [a.copy()], []
        contact_steps, tipped, off, last_u = 0, False, False, np.zeros(2)
        for k in range(n_ctrl):
            t = k * sub * cfg.time_step
            v = controller(poses[-1].copy(), pushers[-1].copy(), t)
            try:
                v = np.asarray(v, float).reshape(2)
            except (TypeError, ValueError):
                raise InvalidArgumentType(f"the controller must return a velocity (vx, vy) in m/s, got {v!r:.40}") \
                    from None
            speed = float(np.hypot(*v))
            if not (np.all(np.isfinite(v)) and speed <= MAX_CONTROLLED_SPEED):
                raise InvalidArgument(f"the controller returned the velocity {v.tolist()} m/s at t = {t:.3f} s; "
                                      f"it must be finite and at most {MAX_CONTROLLED_SPEED:g} m/s")
            commands.append(v)
            if speed > 1e-9:
                last_u = v / speed
            for _ in range(sub):
                pos = np.asarray(p.getBasePositionAndOrientation(self.pusher_id, physicsClientId=c)[0][:2])
                target = target + v * cfg.time_step
                lead = target - pos
                n_lead = float(np.hypot(*lead))
                if n_lead > _MAX_TARGET_LEAD:
                    target = pos + lead * (_MAX_TARGET_LEAD / n_lead)
                p.changeConstraint(self.pusher_cid, [target[0], target[1], z], maxForce=cfg.pusher_max_force,
                                   physicsClientId=c)
                self._step()
                if p.getContactPoints(self.pusher_id, self.object_id, physicsClientId=c):
                    contact_steps += 1
            pose = self.observe()
            pusher = np.asarray(p.getBasePositionAndOrientation(self.pusher_id, physicsClientId=c)[0][:2])
            times.append((k + 1) * sub * cfg.time_step)
            poses.append(pose)
            pushers.append(pusher)
            height, tilt = self._height_and_tilt()
            tipped = tilt > cfg.tip_angle
            off = not (cfg.table_x[0] <= pose[0] <= cfg.table_x[1] and cfg.table_y[0] <= pose[1] <= cfg.table_y[1]) \
                or height < 0.0
            if tipped or off:
                break
        # back off along the last motion, then park and let the object settle
        fast = cfg.push_speed * cfg.transit_speed_factor * cfg.time_step
        end = target.copy()
        for k in range(1, math.ceil(cfg.clearance / fast) + 1):
            back = end - last_u * min(k * fast, cfg.clearance)
            p.changeConstraint(self.pusher_cid, [back[0], back[1], z], maxForce=cfg.pusher_max_force,
                               physicsClientId=c)
            self._step()
        self._park_pusher()
        settle = self._settle()
        after = self.observe()
        height, tilt = self._height_and_tilt()
        tipped = tipped or tilt > cfg.tip_angle
        off = off or not (cfg.table_x[0] <= after[0] <= cfg.table_x[1] and cfg.table_y[0] <= after[1] <= cfg.table_y[1]) \
            or height < 0.0
        return ControlledPushResult(
            times=np.asarray(times), object_path=np.asarray(poses), pusher_path=np.asarray(pushers),
            commands=np.asarray(commands).reshape(-1, 2), pose_before=before, pose_after=after,
            contact_steps=contact_steps, tipped=bool(tipped), off_table=bool(off), settle_steps=settle)

    def _execute_line(self, before, start, u, length) -> PushResult:
        p, c, cfg = self.p, self.client, self.config
        z = self._pusher_z
        p.resetBasePositionAndOrientation(self.pusher_id, [start[0], start[1], z], [0, 0, 0, 1], physicsClientId=c)
        p.resetBaseVelocity(self.pusher_id, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        slow = cfg.push_speed * cfg.time_step
        fast = slow * cfg.transit_speed_factor
        # approach fast through the free part of the clearance, then push slowly
        free = max(0.0, min(length, cfg.clearance - cfg.approach_margin))
        travel = [min(k * fast, free) for k in range(1, math.ceil(free / fast) + 1)] if free > 0 else []
        travel += [min(free + k * slow, length) for k in range(1, max(1, math.ceil((length - free) / slow)) + 1)]
        contact_steps = 0
        max_penetration = 0.0
        for t in travel:
            target = [start[0] + u[0] * t, start[1] + u[1] * t, z]
            p.changeConstraint(self.pusher_cid, target, maxForce=cfg.pusher_max_force, physicsClientId=c)
            self._step()
            pts = p.getContactPoints(self.pusher_id, self.object_id, physicsClientId=c)
            if pts:
                contact_steps += 1
                max_penetration = max(max_penetration, -min(pt[8] for pt in pts))
        end = start + u * length
        for k in range(1, math.ceil(cfg.clearance / fast) + 1):
            t = min(k * fast, cfg.clearance)
            target = [end[0] - u[0] * t, end[1] - u[1] * t, z]
            p.changeConstraint(self.pusher_cid, target, maxForce=cfg.pusher_max_force, physicsClientId=c)
            self._step()
        self._park_pusher()
        settle = self._settle()
        after = self.observe()
        height, tilt = self._height_and_tilt()
        off = not (cfg.table_x[0] <= after[0] <= cfg.table_x[1] and cfg.table_y[0] <= after[1] <= cfg.table_y[1]) \
            or height < 0.0
        return PushResult(
            pose_before=before,
            pose_after=after,
            displacement=se2.relative(before, after),
            contact_steps=contact_steps,
            tipped=tilt > cfg.tip_angle,
            off_table=bool(off),
            settle_steps=settle,
            max_penetration=max_penetration,
        )

    def render(self, width: int = 480, height: int = 360) -> np.ndarray:
        """A top-down-ish RGB image (height, width, 3) uint8 from a fixed camera over the table."""
        p, c = self.p, self.client
        view = p.computeViewMatrix([0.0, -0.45, 0.75], [0.0, 0.0, 0.0], [0, 0, 1], physicsClientId=c)
        proj = p.computeProjectionMatrixFOV(60, width / height, 0.05, 3.0, physicsClientId=c)
        img = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=c)
        return np.asarray(img[2], dtype=np.uint8).reshape(height, width, 4)[..., :3]

    # --- lifetime -----------------------------------------------------------------
    def close(self):
        if self.client is not None and self.client >= 0:
            try:
                self.p.disconnect(physicsClientId=self.client)
            except Exception:  # already disconnected (e.g. GUI window closed)
                pass
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        if getattr(self, "client", None) is not None:
            self.close()


def table_edge_world(spec: ObjectSpec, scene=None, seed: int = 0, gui: bool = False) -> "PushWorld":
    """A world factory: the default PyBullet world on a table with edges
    (``WorldConfig(table_edge=True)``), for pushing an object over the edge."""
    world = PushWorld(spec, WorldConfig(table_edge=True), gui=gui)
    if scene is not None:
        world.add_scene(scene)
    return world
