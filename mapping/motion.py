"""PositionUpdate (Eq. 4): the odometry-predicted pose that seeds the Optimization step."""

from __future__ import annotations

from .se2 import between, compose


def predict_pose(prev_pose, odom_prev, odom_now) -> tuple[float, float, float]:
    """x_hat = x_{t-1} (+) (u_t (-) u_{t-1}) (Eq. 4).

    prev_pose: the last optimized pose in the map frame; odom_prev / odom_now: the odometry
    poses (odometry frame) at the previous and current scan. (x [m], y [m], theta [rad]).
    The odometry increment is taken in the robot frame, so the odometry frame's drift and
    origin do not matter.
    """
    return compose(tuple(prev_pose), between(tuple(odom_prev), tuple(odom_now)))
