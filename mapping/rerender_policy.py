"""When the serial loop closure re-renders: only once the map a tracker sees disagrees with
the pose graph.

A re-render redraws most of the kept scans however little moved (mapping.rerender), so it
is the loop closure's largest cost. Between re-renders each robot's tracker stays in the
frame of the map it matches against (its correction not yet applied, `pending`, maps that
frame into the graph's), so it stays consistent with the map while an optimization moves
the scans around it rigidly. What it cannot absorb is an optimization that moves the scans
it sees against each other (a loop closed onto an old place): a kept scan within
`rerender_view_radius` of the robot's newest node drawn off its optimized pose, seen from
the robot's frame, by more than `rerender_seen_xy` / `rerender_seen_theta`. That, or
`rerender_every_nodes` nodes since the last re-render (the map must not stay stale
forever), makes a re-render due.
"""

from __future__ import annotations

import numpy as np

from mrmap.protocol import se2


def rerender_due(config, poses: np.ndarray, drawn: np.ndarray, newest: dict, pending: dict,
                 added_since: int) -> bool:
    """config: a LoopClosureConfig; poses [n, 3] the graph's estimates and drawn [n, 3] the
    poses the kept scans are drawn at (x [m], y [m], theta [rad]); newest: robot id -> its
    newest node; pending: robot id -> its tracker frame -> graph frame; added_since: nodes
    added since the last re-render. Both thresholds 0: always due."""
    c = config
    if c.rerender_seen_xy <= 0.0 and c.rerender_seen_theta <= 0.0:
        return True
    if 0 < c.rerender_every_nodes <= added_since:
        return True
    for robot, node in newest.items():
        near = np.flatnonzero(np.hypot(poses[:, 0] - poses[node, 0],
                                       poses[:, 1] - poses[node, 1]) <= c.rerender_view_radius)
        # where the robot's frame puts each drawn scan in the graph's frame, against the graph
        d = se2.between(se2.compose(pending[robot], drawn[near]), poses[near])
        if np.any((np.hypot(d[:, 0], d[:, 1]) > c.rerender_seen_xy)
                  | (np.abs(d[:, 2]) > c.rerender_seen_theta)):
            return True
    return False
