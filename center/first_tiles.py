"""The tiles a fleet's first registrations will change, declared as publishers before they
come: every tile within FIRST_TILES_RADIUS_M of each roster robot's initial pose, on every
level.

Why: on an empty map a robot's first registration makes ~50 new tiles at once, and the
center's batch that publishes them paid a publisher declaration and a key's first put for
each, and those were the run's slowest registrations.
Declared at start-up, while nothing is registered yet, that batch pays only its puts. A
robot with an unknown start has no pose to declare around; its tiles are declared at their
first publication, as any tile beyond the radius.
"""

from __future__ import annotations

from mrmap.protocol.geometry import TileGeometry

# a first scan's endpoints are mostly within a room or a corridor's length of the robot;
# farther tiles (a 30 m lidar down a corridor) are declared when first published
FIRST_TILES_RADIUS_M = 15.0


def first_tiles(geometry: TileGeometry, robots) -> list[tuple[int, int, int]]:
    """(level, tx, ty) near every center.config.RobotEntry that has an initial pose, each
    once, sorted."""
    tiles: set[tuple[int, int, int]] = set()
    for robot in robots:
        if robot.initial_pose is not None:
            x, y, _ = robot.initial_pose
            tiles.update(geometry.tiles_within(x, y, FIRST_TILES_RADIUS_M))
    return sorted(tiles)
