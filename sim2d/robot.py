"""A skid-steer robot modelled on a Pioneer 3-AT, as a pymunk dynamic box.

The wheels are not simulated one by one: each tick the traction they can transmit is
applied as a force and a torque that drive the body towards the commanded (v, w), limited
by the tyres' grip, and a lateral friction force resists sideways motion up to its own
limit — beyond it the body skids, as a skid-steer does in fast turns. Collisions with walls
and other robots are pymunk's. Units: metres, seconds, radians, kilograms.
"""

from __future__ import annotations

import math

import numpy as np
import pymunk
from pymunk._chipmunk import lib as _chipmunk

from mrmap.protocol.se2 import wrap

from .config import RobotConfig


class SkidSteerRobot:
    def __init__(self, space: pymunk.Space, robot_id: str, index: int, pose, config: RobotConfig):
        self.robot_id = robot_id
        self.index = index
        c = config
        self._mass = c.mass
        self._inertia = c.mass * (c.length**2 + c.width**2) / 12.0
        self._v_max, self._w_max = c.v_max, c.w_max
        self._a_max, self._alpha_max = c.a_max, c.alpha_max
        self._tau = c.motor_tau
        self._a_trac = c.traction_accel
        self._a_lat = c.lateral_accel
        self._alpha_trac = 2.5 * c.alpha_max  # the tyres' grip limits turning too
        self.body = pymunk.Body(c.mass, self._inertia)
        self.body.position = (float(pose[0]), float(pose[1]))
        self.body.angle = float(pose[2])
        hl, hw = 0.5 * c.length, 0.5 * c.width
        self._corners = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
        self.shape = pymunk.Poly(self.body, [tuple(p) for p in self._corners], radius=0.0)
        self.shape.friction = c.wall_friction
        self.shape.elasticity = 0.0
        # group = index + 1: the robot's own lidar query ignores its own body
        self.shape.filter = pymunk.ShapeFilter(group=index + 1)
        space.add(self.body, self.shape)
        self._cp_body = self.body._body  # chipmunk's cpBody, for the per-tick calls
        self._v_cmd = 0.0
        self._w_cmd = 0.0
        self._v_ref = 0.0
        self._w_ref = 0.0

    @property
    def half_length(self) -> float:
        return float(self._corners[1, 0])

    @property
    def half_width(self) -> float:
        return float(self._corners[2, 1])

    def set_command(self, v: float, w: float) -> None:
        """Commanded forward speed v [m/s] and turn rate w [rad/s], clipped to the limits."""
        self._v_cmd = min(max(float(v), -self._v_max), self._v_max)
        self._w_cmd = min(max(float(w), -self._w_max), self._w_max)

    @property
    def pose(self) -> tuple[float, float, float]:
        # chipmunk's getters called as pymunk's properties call them (the same values), without
        # the properties' Python wrappers: this runs several times a physics tick
        body = self._cp_body
        p = _chipmunk.cpBodyGetPosition(body)
        return (p.x, p.y, wrap(_chipmunk.cpBodyGetAngle(body)))

    def velocity(self) -> tuple[float, float, float]:
        """(forward [m/s], lateral [m/s], turn rate [rad/s]) in the body frame."""
        vel = self.body.velocity
        a = self.body.angle
        c, s = math.cos(a), math.sin(a)
        return (vel.x * c + vel.y * s, -vel.x * s + vel.y * c, self.body.angular_velocity)

    def apply_forces(self, dt: float) -> None:
        """Ramp the reference towards the command (acceleration limits), then set the traction
        force/torque and the lateral friction force for the next physics tick."""
        dv = self._v_cmd - self._v_ref
        lim = self._a_max * dt
        self._v_ref += min(max(dv, -lim), lim)
        dw = self._w_cmd - self._w_ref
        lim = self._alpha_max * dt
        self._w_ref += min(max(dw, -lim), lim)
        # the body's state read once (velocity()'s arithmetic), through chipmunk's own
        # getters and setters, which pymunk's properties wrap (the same calls, the same
        # values): this runs at every physics tick
        body = self._cp_body
        vel = _chipmunk.cpBodyGetVelocity(body)
        a = _chipmunk.cpBodyGetAngle(body)
        c, s = math.cos(a), math.sin(a)
        fwd, lat = vel.x * c + vel.y * s, -vel.x * s + vel.y * c
        w = _chipmunk.cpBodyGetAngularVelocity(body)
        # never push harder than one tick needs to reach the target (no overshoot at small dt)
        tau = max(self._tau, dt)
        a_fwd = min(max((self._v_ref - fwd) / tau, -self._a_trac), self._a_trac)
        a_lat = min(max(-lat / tau, -self._a_lat), self._a_lat)
        alpha = min(max((self._w_ref - w) / tau, -self._alpha_trac), self._alpha_trac)
        m = self._mass
        _chipmunk.cpBodySetForce(body, (m * (a_fwd * c - a_lat * s), m * (a_fwd * s + a_lat * c)))
        _chipmunk.cpBodySetTorque(body, self._inertia * alpha)

    def outline(self) -> np.ndarray:
        """The body's four edges in the world frame [4, 4] (x0, y0, x1, y1) [m]."""
        x, y, a = self.pose
        c, s = math.cos(a), math.sin(a)
        pts = self._corners @ np.array([[c, s], [-s, c]]) + (x, y)
        return np.concatenate([pts, np.roll(pts, -1, axis=0)], axis=1)
