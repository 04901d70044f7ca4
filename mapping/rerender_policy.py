"""When the serial loop closure re-renders: only once a robot's correction not yet applied
is large, or after a count of nodes.

A re-render redraws most of the kept scans however little moved (mapping.rerender), so it
is the loop closure's largest cost. Between re-renders each robot's tracker stays in the
frame of the map it matches against, and its poses enter the graph through its correction
not yet applied (`pending`: that frame -> the graph's). A small pending correction leaves
the map it sees close to the graph; once one exceeds `rerender_correction_xy` /
`rerender_correction_theta`, or `rerender_every_nodes` nodes were added since the last
re-render (the map must not stay stale for long), a re-render is due. Why these
thresholds and not larger ones or another rule: docs/results.md, "the cost of loop closure".
"""

from __future__ import annotations

import math


def rerender_due(config, pending: dict, added_since: int) -> bool:
    """config: a LoopClosureConfig; pending: robot id -> its tracker frame -> graph frame
    (x [m], y [m], theta [rad]); added_since: nodes added since the last re-render. Both
    correction thresholds 0: always due."""
    c = config
    if c.rerender_correction_xy <= 0.0 and c.rerender_correction_theta <= 0.0:
        return True
    if 0 < c.rerender_every_nodes <= added_since:
        return True
    return any(math.hypot(x, y) > c.rerender_correction_xy
               or abs(t) > c.rerender_correction_theta for x, y, t in pending.values())
