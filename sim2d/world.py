"""Worlds: static geometry (convex solids and thin segments), bounds, given robots, and the
ground truth derived from them.

A world comes from (a) the small vector format below, (b) a ROS map_server YAML + image
(occupied pixels become run-length merged rectangles), or (c) a bundled name
(``office_maze``, ``box``). Coordinates: metres, x right, y up; rasters are [row = y, col = x]
with row 0 the lowest y.

Vector format (``.world``, one statement per line, ``#`` comments, angles in DEGREES):

    name office_maze
    bounds XMIN YMIN XMAX YMAX
    thickness T                  # wall thickness for the following wall lines (default 0.1)
    wall X0 Y0 X1 Y1 [X2 Y2 ...] # a polyline of walls of the current thickness (square caps)
    box XMIN YMIN XMAX YMAX      # a solid axis-aligned box
    segment X0 Y0 X1 Y1          # a zero-thickness segment
    start ID X Y THETA_DEG       # a given robot's start pose
    route ID X Y [X Y ...]       # its route waypoints (appended if repeated)
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from mrmap.protocol import mapserver

from .errors import WorldError

WORLDS_DIR = Path(__file__).resolve().parent / "worlds"
DEFAULT_THICKNESS = 0.1


@dataclass(frozen=True, eq=False)
class RobotSpec:
    """One robot of a run: id ("r0", "r1", ...), start pose (x [m], y [m], theta [rad]) and
    route waypoints [k, 2] [m] (may be empty: the robot is then driven by velocity commands)."""

    robot_id: str
    start_pose: tuple[float, float, float]
    route: np.ndarray


@dataclass(frozen=True, eq=False)
class KnownArea:
    """The free/unknown classification a map_server world came with (row 0 = lowest y)."""

    trinary: np.ndarray
    resolution: float
    origin: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class World:
    """Static geometry of a world.

    solids: convex polygons (each float64 [k, 2], counter-clockwise) [m] — walls with
        thickness, boxes, merged occupied pixels;
    thin: zero-thickness segments [m, 4] (x0, y0, x1, y1) [m];
    bounds: (xmin, ymin, xmax, ymax) [m];
    robots: given robots (start poses and routes), possibly empty;
    known: for map_server worlds, the map's own free/unknown classification.
    """

    name: str
    solids: tuple[np.ndarray, ...]
    thin: np.ndarray
    bounds: tuple[float, float, float, float]
    robots: tuple[RobotSpec, ...] = ()
    known: KnownArea | None = None
    source: str = ""
    _cache: dict = field(default_factory=dict, repr=False)

    # ---- geometry ------------------------------------------------------------------
    @cached_property
    def segments(self) -> np.ndarray:
        """Every lidar-visible line [n, 4] (x0, y0, x1, y1) [m]: solid edges and thin walls."""
        parts = [np.concatenate([p, np.roll(p, -1, axis=0)], axis=1) for p in self.solids]
        parts.append(self.thin.reshape(-1, 4))
        return np.ascontiguousarray(np.concatenate(parts, axis=0), dtype=np.float64)

    # ---- ground truth --------------------------------------------------------------
    def grid_frame(self, resolution: float, origin=None, shape=None):
        """(origin_xy, (rows, cols)) of a raster over the bounds (or the given frame)."""
        xmin, ymin, xmax, ymax = self.bounds
        if origin is None:
            origin = (xmin, ymin)
        if shape is None:
            shape = (max(1, math.ceil((ymax - origin[1]) / resolution - 1e-6)),
                     max(1, math.ceil((xmax - origin[0]) / resolution - 1e-6)))
        return (float(origin[0]), float(origin[1])), (int(shape[0]), int(shape[1]))

    def truth_raster(self, resolution: float, origin=None, shape=None):
        """Ground-truth occupancy: bool [rows, cols] (row 0 = lowest y), True where a solid
        overlaps the cell's interior or a thin wall passes through it; and origin_xy [m] of
        the raster's lower-left corner (default: the bounds' lower-left corner)."""
        origin, shape = self.grid_frame(resolution, origin, shape)
        key = ("occ", float(resolution), origin, shape)
        if key not in self._cache:
            self._cache[key] = _rasterize(self.solids, self.thin, resolution, origin, shape)
        return self._cache[key].copy(), origin

    def truth_trinary(self, resolution: float, origin=None, shape=None):
        """Ground truth as a map_server trinary int8 [rows, cols]: 100 occupied, 0 free (the
        interior: for map_server worlds their own free pixels, otherwise every cell not
        connected to the outside of the walls), -1 unknown; and origin_xy [m]."""
        occupied, origin = self.truth_raster(resolution, origin, shape)
        rows, cols = occupied.shape
        if self.known is not None:
            free = self._known_free_at(resolution, origin, occupied.shape) & ~occupied
        else:
            padded = np.zeros((rows + 2, cols + 2), dtype=bool)
            padded[1:-1, 1:-1] = occupied
            from .gridtools import flood_fill

            outside = flood_fill(~padded, [(0, 0)])[1:-1, 1:-1]
            free = ~occupied & ~outside
            if not free.any():  # an open world: everything not occupied is free
                free = ~occupied
        out = np.full(occupied.shape, mapserver.UNKNOWN, dtype=np.int8)
        out[free] = mapserver.FREE
        out[occupied] = mapserver.OCCUPIED
        return out, origin

    def _known_free_at(self, resolution, origin, shape):
        k = self.known
        rows, cols = shape
        cx = origin[0] + (np.arange(cols) + 0.5) * resolution
        cy = origin[1] + (np.arange(rows) + 0.5) * resolution
        gx, gy = np.meshgrid(cx, cy)
        ox, oy, yaw = k.origin
        # world -> map frame (map_server rotates the map about its origin)
        lx = math.cos(yaw) * (gx - ox) + math.sin(yaw) * (gy - oy)
        ly = -math.sin(yaw) * (gx - ox) + math.cos(yaw) * (gy - oy)
        c = np.floor(lx / k.resolution).astype(np.int64)
        r = np.floor(ly / k.resolution).astype(np.int64)
        inside = (r >= 0) & (r < k.trinary.shape[0]) & (c >= 0) & (c < k.trinary.shape[1])
        free = np.zeros(shape, dtype=bool)
        free[inside] = k.trinary[r[inside], c[inside]] == mapserver.FREE
        return free

    def save_truth(self, stem, resolution: float = 0.05):
        """Write the ground truth as map_server ``<stem>.pgm`` + ``<stem>.yaml``; returns the
        two paths."""
        trinary, origin = self.truth_trinary(resolution)
        return mapserver.save_map(stem, trinary, resolution, (origin[0], origin[1], 0.0))

    # ---- robots --------------------------------------------------------------------
    def default_robots(self, n: int, seed: int = 0) -> list:
        """n robots r0..r{n-1}: the world's given robots first, the rest with generated start
        poses and exploring routes. Robot k's spec depends only on (world, seed, k), never on
        n, so a one-robot process and the whole fleet agree."""
        from .routes import generate_robots

        return generate_robots(self, n, seed)


def stable_id_hash(robot_id: str) -> int:
    """A process-independent 32-bit hash of a robot id (for seeding)."""
    return zlib.crc32(robot_id.encode())


# ---------------------------------------------------------------------------------------
# rasterization


def _rasterize(solids, thin, res, origin, shape):
    rows, cols = shape
    ox, oy = origin
    occ = np.zeros(shape, dtype=bool)
    eps = 1e-7 * res
    for poly in solids:
        lo = poly.min(axis=0)
        hi = poly.max(axis=0)
        c0 = max(0, int(math.floor((lo[0] - ox) / res)))
        c1 = min(cols - 1, int(math.floor((hi[0] - ox) / res)))
        r0 = max(0, int(math.floor((lo[1] - oy) / res)))
        r1 = min(rows - 1, int(math.floor((hi[1] - oy) / res)))
        if c0 > c1 or r0 > r1:
            continue
        xs = ox + np.arange(c0, c1 + 1) * res
        ys = oy + np.arange(r0, r1 + 1) * res
        # bounding-box axes: the open cell must overlap the polygon's extent
        okx = (xs + res - eps > lo[0]) & (xs + eps < hi[0])
        oky = (ys + res - eps > lo[1]) & (ys + eps < hi[1])
        hit = oky[:, None] & okx[None, :]
        edges = np.roll(poly, -1, axis=0) - poly
        if not _axis_aligned(edges):
            gx, gy = np.meshgrid(xs + 0.5 * res, ys + 0.5 * res)
            half = 0.5 * res - eps
            for e in edges:
                nrm = np.array([e[1], -e[0]])  # outward for counter-clockwise polygons
                nrm /= np.hypot(*nrm)
                proj = poly @ nrm
                centre = gx * nrm[0] + gy * nrm[1]
                rad = half * (abs(nrm[0]) + abs(nrm[1]))
                hit &= (centre - rad < proj.max()) & (centre + rad > proj.min())
        occ[r0:r1 + 1, c0:c1 + 1] |= hit
    for x0, y0, x1, y1 in np.asarray(thin).reshape(-1, 4):
        n = int(math.hypot(x1 - x0, y1 - y0) / res * 3) + 2
        t = np.linspace(0.0, 1.0, n)
        c = np.floor((x0 + (x1 - x0) * t - ox) / res).astype(np.int64)
        r = np.floor((y0 + (y1 - y0) * t - oy) / res).astype(np.int64)
        ok = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
        occ[r[ok], c[ok]] = True
    return occ


def _axis_aligned(edges) -> bool:
    return bool(np.all((np.abs(edges[:, 0]) < 1e-12) | (np.abs(edges[:, 1]) < 1e-12)))


# ---------------------------------------------------------------------------------------
# construction helpers


def box_polygon(xmin, ymin, xmax, ymax) -> np.ndarray:
    """Counter-clockwise rectangle [4, 2]."""
    return np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]], dtype=np.float64)


def wall_polygon(x0, y0, x1, y1, thickness) -> np.ndarray:
    """A wall of the given thickness along a segment, with square caps (so walls meeting at a
    corner close it): a counter-clockwise rectangle [4, 2]."""
    d = np.array([x1 - x0, y1 - y0], dtype=np.float64)
    length = float(np.hypot(*d))
    if length == 0.0:
        raise WorldError(f"wall ({x0}, {y0}) -> ({x1}, {y1}) has zero length")
    u = d / length * (0.5 * thickness)
    n = np.array([-u[1], u[0]])
    a = np.array([x0, y0]) - u
    b = np.array([x1, y1]) + u
    return np.array([a - n, b - n, b + n, a + n])


def make_world(name, solids, thin=(), bounds=None, robots=(), known=None, source="") -> World:
    """Build a World; bounds default to the geometry's bounding box."""
    solids = tuple(np.ascontiguousarray(p, dtype=np.float64) for p in solids)
    thin = np.asarray(thin, dtype=np.float64).reshape(-1, 4)
    if bounds is None:
        pts = [p for p in solids] + [thin[:, :2], thin[:, 2:]]
        allp = np.concatenate(pts, axis=0)
        if not len(allp):
            raise WorldError(f"world {name}: no geometry and no bounds")
        bounds = (*allp.min(axis=0), *allp.max(axis=0))
    bounds = tuple(float(v) for v in bounds)
    if not (bounds[2] > bounds[0] and bounds[3] > bounds[1]):
        raise WorldError(f"world {name}: empty bounds {bounds}")
    return World(name=name, solids=solids, thin=thin, bounds=bounds, robots=tuple(robots),
                 known=known, source=source)


# ---------------------------------------------------------------------------------------
# loading


def load_world(name_or_path) -> World:
    """A bundled world name ("office_maze", "box"), a ``.world`` vector file, or a ROS
    map_server ``.yaml``. Raises WorldError (or protocol FormatError for a bad map_server
    file) naming the file and line."""
    text = str(name_or_path)
    path = Path(text)
    if not path.suffix and not path.exists():
        bundled = WORLDS_DIR / f"{text}.world"
        if not bundled.is_file():
            names = sorted(p.stem for p in WORLDS_DIR.glob("*.world"))
            raise WorldError(f"no bundled world named {text!r} (bundled: {', '.join(names)})")
        path = bundled
    if path.suffix.lower() in (".yaml", ".yml"):
        return world_from_mapserver(path)
    if not path.is_file():
        raise WorldError(f"world file {path} not found")
    return parse_world(path.read_text(), str(path))


def parse_world(text: str, source: str = "<world>") -> World:
    """Parse the vector format (see the module docstring)."""
    name = Path(source).stem
    bounds = None
    thickness = DEFAULT_THICKNESS
    solids: list[np.ndarray] = []
    thin: list[tuple[float, float, float, float]] = []
    starts: dict[str, tuple[float, float, float]] = {}
    routes: dict[str, list[tuple[float, float]]] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].split()
        if not line:
            continue
        kind, args = line[0], line[1:]
        where = f"{source}:{lineno}"
        if kind == "name":
            if len(args) != 1:
                raise WorldError(f"{where}: 'name' takes one word")
            name = args[0]
            continue
        if kind in ("start", "route"):
            if not args:
                raise WorldError(f"{where}: '{kind}' needs a robot id")
            rid, args = args[0], args[1:]
        nums = _numbers(args, where)
        if kind == "bounds":
            _need(nums, 4, where, kind)
            bounds = tuple(nums)
        elif kind == "thickness":
            _need(nums, 1, where, kind)
            if nums[0] < 0:
                raise WorldError(f"{where}: thickness must be >= 0")
            thickness = nums[0]
        elif kind == "wall":
            if len(nums) < 4 or len(nums) % 2:
                raise WorldError(f"{where}: 'wall' takes >= 2 points (x y pairs), got {args}")
            pts = np.array(nums).reshape(-1, 2)
            for a, b in zip(pts[:-1], pts[1:], strict=True):
                if thickness > 0:
                    try:
                        solids.append(wall_polygon(*a, *b, thickness))
                    except WorldError as exc:
                        raise WorldError(f"{where}: {exc}") from None
                else:
                    thin.append((*a, *b))
        elif kind == "box":
            _need(nums, 4, where, kind)
            if not (nums[2] > nums[0] and nums[3] > nums[1]):
                raise WorldError(f"{where}: box needs XMIN < XMAX and YMIN < YMAX")
            solids.append(box_polygon(*nums))
        elif kind == "segment":
            _need(nums, 4, where, kind)
            thin.append(tuple(nums))
        elif kind == "start":
            _need(nums, 3, where, kind)
            starts[rid] = (nums[0], nums[1], math.radians(nums[2]))
        elif kind == "route":
            if len(nums) % 2:
                raise WorldError(f"{where}: 'route' takes x y pairs")
            routes.setdefault(rid, []).extend(zip(nums[::2], nums[1::2], strict=True))
        else:
            raise WorldError(f"{where}: unknown statement {kind!r} (expected name, bounds, "
                             "thickness, wall, box, segment, start, route)")
    missing = sorted(set(routes) - set(starts))
    if missing:
        raise WorldError(f"{source}: route without a start for robot(s) {missing}")
    ids = sorted(starts, key=_robot_order)
    expected = [f"r{k}" for k in range(len(ids))]
    if ids != expected:
        raise WorldError(f"{source}: given robots must be named r0..r{len(ids) - 1}, got {ids}")
    robots = [RobotSpec(rid, starts[rid], np.array(routes.get(rid, []), dtype=np.float64)
                        .reshape(-1, 2)) for rid in ids]
    try:
        return make_world(name, solids, thin, bounds, robots, source=source)
    except WorldError as exc:
        raise WorldError(f"{source}: {exc}") from None


def _robot_order(rid: str):
    return (len(rid), rid)


def _numbers(args, where):
    try:
        vals = [float(a) for a in args]
    except ValueError:
        raise WorldError(f"{where}: expected numbers, got {' '.join(args)!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise WorldError(f"{where}: numbers must be finite")
    return vals


def _need(nums, n, where, kind):
    if len(nums) != n:
        raise WorldError(f"{where}: '{kind}' takes {n} numbers, got {len(nums)}")


def world_from_mapserver(yaml_path) -> World:
    """A world from a ROS map_server YAML: every occupied pixel is solid (run-length merged
    into few rectangles), free/unknown as in the map. Honours resolution, origin (x, y, yaw),
    negate and the thresholds via protocol.mapserver.load_map."""
    m = mapserver.load_map(yaml_path)
    rects = merge_rectangles(m.trinary == mapserver.OCCUPIED)
    res = m.resolution
    ox, oy, yaw = m.origin
    cos, sin = math.cos(yaw), math.sin(yaw)

    def to_world(p):
        return np.stack([ox + cos * p[:, 0] - sin * p[:, 1],
                         oy + sin * p[:, 0] + cos * p[:, 1]], axis=1)

    solids = [to_world(box_polygon(c0 * res, r0 * res, c1 * res, r1 * res))
              for r0, r1, c0, c1 in rects]
    rows, cols = m.trinary.shape
    corners = to_world(box_polygon(0.0, 0.0, cols * res, rows * res))
    bounds = (*corners.min(axis=0), *corners.max(axis=0))
    known = KnownArea(m.trinary, res, m.origin)
    return make_world(Path(yaml_path).stem, solids, (), bounds, (), known, str(yaml_path))


def merge_rectangles(mask: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover a bool mask [rows, cols] with disjoint rectangles (r0, r1, c0, c1), half-open,
    by merging each row's runs with identical runs in the rows above."""
    mask = np.asarray(mask, dtype=bool)
    rects = []
    active: dict[tuple[int, int], int] = {}  # (c0, c1) -> first row
    for r in range(mask.shape[0] + 1):
        runs = set()
        if r < mask.shape[0]:
            row = np.concatenate([[False], mask[r], [False]]).astype(np.int8)
            d = np.diff(row)
            runs = set(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(),
                           strict=True))
        for run in list(active):
            if run not in runs:
                rects.append((active.pop(run), r, run[0], run[1]))
        for run in runs:
            active.setdefault(run, r)
    return rects
