"""Drivers: what (v, w) a robot is commanded at each scan.

``VelocityCommand`` holds an externally set command. ``RouteFollower`` drives to the route's
waypoints in turn with a reactive layer on the latest scan: it slows down and stops before
obstacles in front, turns towards the more open side when blocked, keeps off side walls,
and backs off when it has made no progress for a while, then re-plans around the obstacle
(robots never stay stuck on a wall).
"""

from __future__ import annotations

import math

import numpy as np

from mrmap.protocol.messages import Scan
from mrmap.protocol.se2 import wrap

from .config import FollowerConfig, RouteEnd
from .reaction_kernel import react


class VelocityCommand:
    """A constant command until changed: v [m/s], w [rad/s]."""

    def __init__(self, v: float = 0.0, w: float = 0.0):
        self.v, self.w = float(v), float(w)

    def command(self, time: float, pose, scan: Scan | None) -> tuple[float, float]:
        return self.v, self.w


class RouteFollower:
    """``planner(from_xy, to_xy) -> waypoints [k, 2]`` (optional) re-plans around whatever
    stopped the robot (another robot, a cut corner); ``backoff_time`` [s] differs between
    robots so two that block each other do not retry in lock-step."""

    def __init__(self, route: np.ndarray, config: FollowerConfig, v_max: float, w_max: float,
                 half_length: float, half_width: float, beam_angles: np.ndarray,
                 planner=None, backoff_time: float = 1.0):
        self._route = np.asarray(route, dtype=np.float64).reshape(-1, 2)
        self._c = config
        self._v_max = min(config.cruise_speed, v_max)
        self._w_max = w_max
        self._hl, self._hw = half_length, half_width
        self._cos = np.cos(beam_angles)
        self._sin = np.sin(beam_angles)
        self._idx = 0
        self._done = len(self._route) == 0
        self._best = math.inf
        self._best_time = 0.0
        self._backoff_until = -1.0
        self._backoff_turn = 1.0
        self._failures = 0
        self._planner = planner
        self._backoff_time = backoff_time
        self._position = (0.0, 0.0)

    @property
    def waypoint_index(self) -> int:
        return self._idx

    @property
    def finished(self) -> bool:
        return self._done

    def command(self, time: float, pose, scan: Scan | None) -> tuple[float, float]:
        """(v, w) for the robot at pose (x, y, theta) given its latest scan (or None)."""
        c = self._c
        if self._done:
            return 0.0, 0.0
        x, y, th = pose
        self._position = (x, y)
        target = self._advance(x, y)
        if target is None:
            return 0.0, 0.0
        if time < self._backoff_until:
            return -0.15, self._backoff_turn
        dist = math.hypot(target[0] - x, target[1] - y)
        if self._watch_progress(time, dist):
            return -0.15, self._backoff_turn
        err = wrap(math.atan2(target[1] - y, target[0] - x) - th)
        w = c.heading_gain * err
        v = 0.0 if abs(err) > c.turn_in_place_angle else self._v_max * math.cos(err)
        v = min(v, max(0.15, 1.2 * dist))  # ease into the waypoint
        if scan is not None:
            v, w = self._react(scan, v, w, err)
        return v, min(max(w, -self._w_max), self._w_max)

    # ---- helpers ---------------------------------------------------------------------
    def _advance(self, x, y):
        while True:
            wp = self._route[self._idx]
            if math.hypot(wp[0] - x, wp[1] - y) > self._c.waypoint_tolerance:
                return wp
            self._next_waypoint()
            if self._done:
                return None

    def _next_waypoint(self):
        self._idx += 1
        self._best = math.inf
        self._failures = 0
        if self._idx >= len(self._route):
            if self._c.route_end is RouteEnd.REVERSE and len(self._route) > 1:
                self._route = self._route[::-1].copy()
                self._idx = 1
            else:
                self._done = True

    def _watch_progress(self, time, dist) -> bool:
        """True when the robot is found stuck now (it then backs off)."""
        if dist < self._best - 0.1:
            self._best = dist
            self._best_time = time
            return False
        if time - self._best_time <= self._c.stuck_time:
            return False
        # stuck: back off turning, alternately left and right; re-plan to the waypoint;
        # skip it after three tries
        self._failures += 1
        failures = self._failures
        self._backoff_turn = 0.8 if failures % 2 else -0.8
        self._backoff_until = time + self._backoff_time
        self._best = math.inf
        self._best_time = time + self._backoff_time
        if failures >= 3:
            self._next_waypoint()
        elif self._planner is not None:
            self._replan()
            self._failures = failures  # a re-plan is not progress
        return True

    def _replan(self):
        here = self._position
        target = self._route[self._idx]
        path = self._planner(here, target)
        if len(path) >= 2:  # a detour, not just the straight line
            self._route = np.vstack([self._route[:self._idx], path[:-1],
                                     self._route[self._idx:]])

    def _react(self, scan: Scan, v, w, err):
        """The command after reacting to the scan (sim2d.reaction_kernel.react)."""
        c = self._c
        return react(scan.ranges, scan.range_max, self._cos, self._sin, self._hl, self._hw,
                     self._v_max, self._w_max, c.slow_clearance, c.stop_clearance,
                     c.side_clearance, v, w, err)
