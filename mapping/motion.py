"""PositionUpdate (Eq. 4): the odometry-predicted pose that seeds the Optimization step."""

from __future__ import annotations

from mrmap.protocol.se2 import between, compose


def odometry_increment(odom_prev, odom_now) -> tuple[float, float, float]:
    """u_t (-) u_{t-1}: the robot's motion between two odometry poses (odometry frame), in the
    robot frame of the earlier one, so the odometry frame's drift and origin do not matter.
    (x [m], y [m], theta [rad]) tuples."""
    return between(tuple(odom_prev), tuple(odom_now))


def predict_pose(prev_pose, increment) -> tuple[float, float, float]:
    """x_hat = x_{t-1} (+) (u_t (-) u_{t-1}) (Eq. 4).

    prev_pose: the last optimized pose in the map frame; increment: the motion since, in the
    robot frame (`odometry_increment`, or a scan-to-scan estimate of it). (x [m], y [m],
    theta [rad]) tuples.
    """
    return compose(tuple(prev_pose), tuple(increment))
