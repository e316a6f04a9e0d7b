"""The plant drawn for Foxglove's 3D panel: foxglove.SceneUpdate entities and FrameTransforms.

Pendulum and cart-pole: world frame x to the right, z up; the pendulum swings in the x-z plane
(seen from -y, theta = 0 upright and counter-clockwise positive, as in the FMU). Frames: world ->
pole (pendulum), or world -> cart -> pole (cart-pole).
Vehicle: the world frame is the track's x-y plane (z up); the track edges, the track surface
coloured by the friction coefficient (red mu 0.4 ... green mu 1.0), the car in the frame `vehicle`
(world -> vehicle from x, y, yaw), and the MPC's planned path (the nominal action sequence rolled
out through the controller's model at each MPC update) as a line in the world frame.
Every timestamp is simulated time. The static entities are sent every ``full_every`` scene
periods (so a viewer that seeks finds them); in between ``partial`` sends only what changes.
"""
from __future__ import annotations

import math

import foxglove.messages as fg

from typing import TYPE_CHECKING

import numpy as np

from plant_models.registry import PlantSpec

if TYPE_CHECKING:
    from scenarios.race import Race

_GREY = fg.Color(r=0.6, g=0.6, b=0.6, a=1.0)
_ORANGE = fg.Color(r=1.0, g=0.55, b=0.1, a=1.0)
_BLUE = fg.Color(r=0.2, g=0.45, b=0.9, a=1.0)


def _ts(t: float) -> fg.Timestamp:
    n = int(round(t * 1e9))
    return fg.Timestamp(n // 1_000_000_000, n % 1_000_000_000)


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> fg.Pose:
    return fg.Pose(position=fg.Vector3(x=x, y=y, z=z), orientation=fg.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def _pole_rotation(theta: float) -> fg.Quaternion:
    # counter-clockwise seen from -y = rotation about +y by -theta
    return fg.Quaternion(x=0.0, y=math.sin(-theta / 2), z=0.0, w=math.cos(-theta / 2))


class Scene:
    """A pole on a pivot or on a cart (the pendulum, the cart-pole): the plant's ``scene`` spec names
    the angle state, the cart position state (None: a fixed pivot) and the pole length."""

    full_every = 20  # scene periods between two full updates
    draws_plan = False  # the engine rolls the MPC's plan out only for a scene that draws it

    def __init__(self, plant: PlantSpec):
        self.plant = plant
        scene = plant.scene
        self.length = scene.pole_length
        self.cart = scene.cart_state is not None
        self._i_theta = plant.states.index(scene.angle_state)
        self._i_x = plant.states.index(scene.cart_state) if scene.cart_state is not None else None
        # the transforms' constant parts, made once (foxglove's messages cannot be changed from Python)
        self._identity = fg.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        self._origin = fg.Vector3(x=0.0, y=0.0, z=0.0)

    def update(self, t: float) -> fg.SceneUpdate:
        """The entities (drawn relative to their moving frames, so they are sent rarely)."""
        L = self.length
        ts = _ts(t)
        entities = [
            fg.SceneEntity(timestamp=ts, frame_id="pole", id="pole", frame_locked=True,
                           cubes=[fg.CubePrimitive(pose=_pose(z=L / 2), size=fg.Vector3(x=0.04, y=0.04, z=L), color=_ORANGE)],
                           spheres=[fg.SpherePrimitive(pose=_pose(z=L), size=fg.Vector3(x=0.1, y=0.1, z=0.1), color=_ORANGE)]),
        ]
        if self.cart:
            entities.append(fg.SceneEntity(
                timestamp=ts, frame_id="cart", id="cart", frame_locked=True,
                cubes=[fg.CubePrimitive(pose=_pose(z=-0.075), size=fg.Vector3(x=0.4, y=0.2, z=0.15), color=_BLUE)]))
            entities.append(fg.SceneEntity(
                timestamp=ts, frame_id="world", id="track", frame_locked=True,
                cubes=[fg.CubePrimitive(pose=_pose(z=-0.16), size=fg.Vector3(x=10.0, y=0.05, z=0.02), color=_GREY)]))
        else:
            entities.append(fg.SceneEntity(
                timestamp=ts, frame_id="world", id="pivot", frame_locked=True,
                spheres=[fg.SpherePrimitive(pose=_pose(), size=fg.Vector3(x=0.06, y=0.06, z=0.06), color=_GREY)]))
        return fg.SceneUpdate(entities=entities)

    def partial(self, t: float) -> fg.SceneUpdate | None:
        return None

    def plan(self, states: np.ndarray) -> None:
        """A planned trajectory (not drawn for the pendulum and cart-pole)."""

    def transforms(self, t: float, x) -> list[fg.FrameTransform]:
        ts = _ts(t)
        theta = float(x[self._i_theta])
        if self.cart:
            return [
                fg.FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id="cart",
                                  translation=fg.Vector3(x=float(x[self._i_x]), y=0.0, z=0.0), rotation=self._identity),
                fg.FrameTransform(timestamp=ts, parent_frame_id="cart", child_frame_id="pole",
                                  translation=self._origin, rotation=_pole_rotation(theta)),
            ]
        return [fg.FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id="pole",
                                  translation=self._origin, rotation=_pole_rotation(theta))]


def _mu_color(mu: float) -> fg.Color:
    f = min(max((mu - 0.4) / 0.6, 0.0), 1.0)  # 0.4 red ... 1.0 green
    return fg.Color(r=1.0 - 0.8 * f, g=0.25 + 0.6 * f, b=0.2, a=0.8)


class VehicleScene:
    """The race: track, friction zones, car and the MPC's plan."""

    draws_plan = True
    full_every = 200  # the track is large (about 5000 points): every 10 s at the default 50 ms period

    def __init__(self, plant: PlantSpec, race: "Race", ds: float = 2.0):
        self.plant = plant
        self.race = race
        self._ix, self._iy, self._iyaw = (plant.states.index(n) for n in ("x", "y", "yaw"))
        track = race.track
        c = track.sample(ds)
        nx, ny = -np.sin(c["psi"]), np.cos(c["psi"])
        w = track.half_width
        self._left = [fg.Point3(x=float(x), y=float(y), z=0.0) for x, y in zip(c["x"] + w * nx, c["y"] + w * ny)]
        self._right = [fg.Point3(x=float(x), y=float(y), z=0.0) for x, y in zip(c["x"] - w * nx, c["y"] - w * ny)]
        mu = race.zones.mu_at(c["s"], track.length)
        pts, cols = [], []
        for i in range(len(c["s"]) - 1):  # two triangles per strip cell, coloured by its mu
            a, b, cc, d = self._left[i], self._right[i], self._left[i + 1], self._right[i + 1]
            col = _mu_color(float(mu[i]))
            pts += [a, b, cc, b, d, cc]
            cols += [col] * 6
        self._surface = fg.TriangleListPrimitive(pose=_pose(z=-0.02), points=pts, colors=cols)
        self._plan: list[fg.Point3] = []
        self._plan_dirty = False

    def update(self, t: float) -> fg.SceneUpdate:
        ts = _ts(t)
        edge = dict(type=fg.LinePrimitiveLineType.LineStrip, thickness=0.3, scale_invariant=False, color=_GREY)
        entities = [
            fg.SceneEntity(timestamp=ts, frame_id="world", id="track", frame_locked=True,
                           lines=[fg.LinePrimitive(pose=_pose(), points=self._left, **edge),
                                  fg.LinePrimitive(pose=_pose(), points=self._right, **edge)],
                           triangles=[self._surface]),
            fg.SceneEntity(timestamp=ts, frame_id="vehicle", id="car", frame_locked=True,
                           cubes=[fg.CubePrimitive(pose=_pose(z=0.85), size=fg.Vector3(x=4.95, y=1.96, z=1.7), color=_BLUE)]),
        ]
        plan = self._plan_entity(ts)
        if plan is not None:
            entities.append(plan)
        return fg.SceneUpdate(entities=entities)

    def _plan_entity(self, ts: fg.Timestamp) -> fg.SceneEntity | None:
        if not self._plan:
            return None
        self._plan_dirty = False
        return fg.SceneEntity(timestamp=ts, frame_id="world", id="mpc_plan", frame_locked=True,
                              lines=[fg.LinePrimitive(type=fg.LinePrimitiveLineType.LineStrip, pose=_pose(z=0.1),
                                                      thickness=0.25, scale_invariant=False, color=_ORANGE,
                                                      points=self._plan)])

    def partial(self, t: float) -> fg.SceneUpdate | None:
        if not self._plan_dirty:
            return None
        entity = self._plan_entity(_ts(t))
        return fg.SceneUpdate(entities=[entity]) if entity is not None else None

    def plan(self, states: np.ndarray) -> None:
        """The planned states [T, n] in the controller's order (vx, vy, r, px, py, yaw)."""
        xy = np.asarray(states)[:, 3:5]
        self._plan = [fg.Point3(x=float(x), y=float(y), z=0.0) for x, y in xy]
        self._plan_dirty = True

    def transforms(self, t: float, x) -> list[fg.FrameTransform]:
        yaw = float(x[self._iyaw])
        rot = fg.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        return [fg.FrameTransform(timestamp=_ts(t), parent_frame_id="world", child_frame_id="vehicle",
                                  translation=fg.Vector3(x=float(x[self._ix]), y=float(x[self._iy]), z=0.0),
                                  rotation=rot)]


SCENES = ("pole", "vehicle")


def make_scene(plant: PlantSpec, race: "Race | None" = None) -> Scene | VehicleScene:
    """The scene the plant's description asks for (the vehicle's needs the race's track)."""
    kind = plant.scene.kind
    if kind == "vehicle":
        if race is None:
            raise ValueError(f"the {plant.name}'s vehicle scene draws a race track: the scenario needs a [race] table")
        return VehicleScene(plant, race)
    if kind == "pole":
        return Scene(plant)
    raise ValueError(f"plant {plant.name!r}: unknown scene kind {kind!r} (known: {', '.join(SCENES)})")
