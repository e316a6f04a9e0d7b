"""The plant drawn for Foxglove's 3D panel: foxglove.SceneUpdate entities and FrameTransforms.

World frame: x to the right, z up; the pendulum swings in the x-z plane (seen from -y, theta = 0
upright and counter-clockwise positive, as in the FMU). Frames: world -> pole (pendulum), or
world -> cart -> pole (cart-pole). Every timestamp is simulated time.
"""
from __future__ import annotations

import math

import foxglove.messages as fg

from scenarios.plant_profiles import PlantProfile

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
    def __init__(self, profile: PlantProfile, length: float = 1.0):
        self.profile = profile
        self.length = length
        self.cart = profile.name == "cartpole"
        self._i_theta = profile.states.index("theta")
        self._i_x = profile.states.index("x") if self.cart else None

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

    def transforms(self, t: float, x) -> list[fg.FrameTransform]:
        ts = _ts(t)
        theta = float(x[self._i_theta])
        identity = fg.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        if self.cart:
            return [
                fg.FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id="cart",
                                  translation=fg.Vector3(x=float(x[self._i_x]), y=0.0, z=0.0), rotation=identity),
                fg.FrameTransform(timestamp=ts, parent_frame_id="cart", child_frame_id="pole",
                                  translation=fg.Vector3(x=0.0, y=0.0, z=0.0), rotation=_pole_rotation(theta)),
            ]
        return [fg.FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id="pole",
                                  translation=fg.Vector3(x=0.0, y=0.0, z=0.0), rotation=_pole_rotation(theta))]
