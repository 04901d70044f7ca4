"""ROS map_server maps: YAML + PGM/PNG in, and out so map_server / nav2 reload them exactly.

Pixel rules follow ROS map_server's ``image_loader`` (see ``_pixel_rules``): a pixel's shade
is the mean of its colour channels (in ``trinary`` mode an alpha channel is averaged in too);
``p = (255 - shade) / 255`` (or ``shade / 255`` when ``negate``); ``p > occupied_thresh`` is
occupied, ``p < free_thresh`` is free, anything between is unknown (``trinary``) or scaled to
1..99 (``scale``, where a fully transparent pixel is unknown); ``raw`` keeps the shade as is.

Arrays here are flipped relative to the image: row 0 is the LOWEST y (the image's bottom
row), so ``grid[row, col]`` covers world
``x in origin_x + [col, col+1) * res``, ``y in origin_y + [row, row+1) * res``
(for origin yaw 0; a non-zero yaw rotates the map about its origin, as in map_server).

The YAML is parsed by a small reader for the flat ``key: value`` files map_server uses
(PyYAML is not a dependency).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np
import yaml

from .errors import FormatError

FREE, UNKNOWN, OCCUPIED = 0, -1, 100
# What map_saver writes for free / occupied / unknown cells.
PGM_FREE, PGM_OCCUPIED, PGM_UNKNOWN = 254, 0, 205
SAVE_OCCUPIED_THRESH = 0.65
SAVE_FREE_THRESH = 0.196


class MapMode(Enum):
    TRINARY = "trinary"
    SCALE = "scale"
    RAW = "raw"


@dataclass(frozen=True)
class MapServerMap:
    """A map as map_server would publish it, row 0 = lowest y.

    trinary: int8 [rows, cols], -1 unknown / 0 free / 100 occupied, from the thresholds
        (pixels between the thresholds are unknown whatever the mode).
    grid: int8 [rows, cols], the OccupancyGrid data map_server publishes for ``mode``
        (equal to ``trinary`` in trinary mode; 1..99 between thresholds in scale mode;
        the shade in raw mode).
    occupancy: float32 [rows, cols], the occupancy probability p of each pixel.
    resolution: cell side [m]; origin: (x [m], y [m], yaw [rad]) of the lower-left pixel corner.
    """

    trinary: np.ndarray
    resolution: float
    origin: tuple[float, float, float]
    occupancy: np.ndarray
    grid: np.ndarray
    negate: bool = False
    occupied_thresh: float = SAVE_OCCUPIED_THRESH
    free_thresh: float = SAVE_FREE_THRESH
    mode: MapMode = MapMode.TRINARY
    image_path: Path | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.trinary.shape

    @property
    def width_m(self) -> float:
        return self.trinary.shape[1] * self.resolution

    @property
    def height_m(self) -> float:
        return self.trinary.shape[0] * self.resolution


# ---------------------------------------------------------------------------------------
# YAML


class _MapYamlLoader(yaml.SafeLoader):
    """PyYAML's safe loader, plus YAML 1.2's exponent floats without a dot (`5e-2`), which
    map_server's yaml-cpp reads as numbers and YAML 1.1 as strings."""


_MapYamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


def parse_map_yaml(text: str, name: str = "<yaml>") -> dict:
    """A map_server YAML's top-level mapping (PyYAML's safe loader: block or flow style, any
    valid YAML); FormatError naming the file and line otherwise."""
    try:
        meta = yaml.load(text, Loader=_MapYamlLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{name}:{mark.line + 1}" if mark is not None else name
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise FormatError(f"{where}: not valid YAML: {problem}") from None
    if not isinstance(meta, dict):
        raise FormatError(f"{name}: expected a YAML mapping (image: ..., resolution: ...), "
                          f"got {type(meta).__name__}")
    return meta


# ---------------------------------------------------------------------------------------
# images


def _read_pgm(path: Path) -> np.ndarray:
    """PGM (P5 binary, 8 or 16 bit; P2 ascii) -> uint8 [rows, cols] in image order (0 = top)."""
    data = path.read_bytes()
    if data[:2] not in (b"P5", b"P2"):
        raise FormatError(f"{path}: not a PGM (magic {data[:2]!r}, expected P5 or P2)")
    # header: magic, width, height, maxval, separated by whitespace and comments
    tokens: list[bytes] = []
    pos = 2
    n = len(data)
    while len(tokens) < 3:
        while pos < n and data[pos : pos + 1].isspace():
            pos += 1
        if pos < n and data[pos : pos + 1] == b"#":
            while pos < n and data[pos : pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        start = pos
        while pos < n and not data[pos : pos + 1].isspace() and data[pos : pos + 1] != b"#":
            pos += 1
        if start == pos:
            raise FormatError(f"{path}: truncated PGM header")
        tokens.append(data[start:pos])
    try:
        width, height, maxval = (int(t) for t in tokens)
    except ValueError:
        raise FormatError(f"{path}: PGM header {tokens!r} is not three integers") from None
    if width <= 0 or height <= 0 or not (0 < maxval < 65536):
        raise FormatError(f"{path}: PGM size {width}x{height} maxval {maxval} invalid")
    count = width * height
    if data[:2] == b"P5":
        pos += 1  # exactly one whitespace byte before the raster
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
        need = count * dtype.itemsize
        if len(data) - pos < need:
            raise FormatError(f"{path}: PGM raster truncated ({len(data) - pos} of {need} bytes)")
        values = np.frombuffer(data, dtype=dtype, count=count, offset=pos).astype(np.int64)
    else:
        parts = data[pos:].split()
        if len(parts) < count:
            raise FormatError(f"{path}: P2 raster has {len(parts)} of {count} values")
        try:
            values = np.array([int(p) for p in parts[:count]], dtype=np.int64)
        except ValueError:
            raise FormatError(f"{path}: P2 raster has a non-integer value") from None
    if values.size and (values.min() < 0 or values.max() > maxval):
        raise FormatError(f"{path}: PGM value outside [0, {maxval}]")
    if maxval != 255:
        values = (values * 255 + maxval // 2) // maxval
    return values.astype(np.uint8).reshape(height, width)


def _read_image(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Image -> (colour channels uint8 [rows, cols, c], alpha uint8 [rows, cols] or None)."""
    if path.suffix.lower() == ".pgm":
        try:
            return _read_pgm(path)[:, :, None], None
        except FormatError:
            raise
        except OSError as exc:
            raise FormatError(f"{path}: cannot read image: {exc}") from None
    from PIL import Image  # lazily: only PNG & co. need pillow

    try:
        with Image.open(path) as img:
            img.load()
            if img.mode == "P":
                img = img.convert("RGBA" if "transparency" in img.info else "RGB")
            elif img.mode in ("I;16", "I;16B", "I;16L", "I"):
                arr16 = np.asarray(img, dtype=np.int64)
                return (np.clip(arr16 >> 8, 0, 255).astype(np.uint8))[:, :, None], None
            elif img.mode in ("1", "F"):
                img = img.convert("L")
            elif img.mode not in ("L", "LA", "RGB", "RGBA"):
                img = img.convert("RGBA" if "A" in img.mode else "RGB")
            arr = np.asarray(img, dtype=np.uint8)
            has_alpha = img.mode in ("LA", "RGBA")
    except OSError as exc:
        raise FormatError(f"{path}: cannot read image: {exc}") from None
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if has_alpha:
        return arr[:, :, :-1], arr[:, :, -1]
    return arr, None


def _pixel_rules(colour, alpha, negate, occupied_thresh, free_thresh, mode):
    """map_server's per-pixel rules; inputs in image order, outputs flipped (row 0 = lowest y)."""
    channels = colour.astype(np.float64)
    if mode is MapMode.TRINARY and alpha is not None:
        # map_server averages alpha in with the colours in trinary mode
        channels = np.concatenate([channels, alpha[:, :, None].astype(np.float64)], axis=2)
    shade = channels.mean(axis=2)
    if negate:
        shade = 255.0 - shade
    occ = (255.0 - shade) / 255.0
    occupied = occ > occupied_thresh
    free = occ < free_thresh
    trinary = np.full(shade.shape, UNKNOWN, dtype=np.int8)
    trinary[free] = FREE
    trinary[occupied] = OCCUPIED
    if mode is MapMode.TRINARY:
        grid = trinary.copy()
    elif mode is MapMode.SCALE:
        ratio = (occ - free_thresh) / (occupied_thresh - free_thresh)
        grid = np.where(occupied, OCCUPIED, np.where(free, FREE, 1 + 98 * ratio))
        if alpha is not None:
            grid = np.where(alpha == 0, UNKNOWN, grid)  # fully transparent: unknown
        grid = grid.astype(np.int8)
    else:  # RAW: the shade as the cell value (int8 wraps as in map_server's char cast)
        grid = shade.astype(np.int64).astype(np.uint8).view(np.int8)
    flip = slice(None, None, -1)
    return (np.ascontiguousarray(trinary[flip]), np.ascontiguousarray(grid[flip]),
            np.ascontiguousarray(occ[flip].astype(np.float32)))


# ---------------------------------------------------------------------------------------
# load / save


def _number(meta: dict, key: str, yaml_path: Path, default=None) -> float:
    if key not in meta:
        if default is None:
            raise FormatError(f"{yaml_path}: missing key '{key}'")
        return default
    value = meta[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise FormatError(f"{yaml_path}: '{key}' must be a finite number, got {value!r}")
    return float(value)


def load_map(yaml_path: str | Path) -> MapServerMap:
    """Read a ROS map_server YAML and its image (PGM P5/P2, PNG or anything pillow reads).

    A relative ``image`` path is relative to the YAML's folder. Raises FormatError naming the
    file for anything missing or malformed.
    """
    yaml_path = Path(yaml_path)
    try:
        text = yaml_path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(f"{yaml_path}: cannot read map YAML: {exc}") from None
    meta = parse_map_yaml(text, str(yaml_path))
    image = meta.get("image")
    if not isinstance(image, str) or not image:
        raise FormatError(f"{yaml_path}: missing or invalid key 'image'")
    resolution = _number(meta, "resolution", yaml_path)
    if resolution <= 0:
        raise FormatError(f"{yaml_path}: 'resolution' must be > 0, got {resolution}")
    origin = meta.get("origin")
    if (not isinstance(origin, list) or len(origin) != 3
            or not all(isinstance(v, int | float) and not isinstance(v, bool)
                       and math.isfinite(v) for v in origin)):
        raise FormatError(f"{yaml_path}: 'origin' must be [x, y, yaw] numbers, got {origin!r}")
    negate_raw = meta.get("negate", 0)
    if negate_raw not in (0, 1, True, False):
        raise FormatError(f"{yaml_path}: 'negate' must be 0 or 1, got {negate_raw!r}")
    occupied_thresh = _number(meta, "occupied_thresh", yaml_path, SAVE_OCCUPIED_THRESH)
    free_thresh = _number(meta, "free_thresh", yaml_path, SAVE_FREE_THRESH)
    if not (0.0 <= free_thresh <= occupied_thresh <= 1.0):
        raise FormatError(f"{yaml_path}: need 0 <= free_thresh <= occupied_thresh <= 1, got "
                          f"{free_thresh}, {occupied_thresh}")
    mode_raw = meta.get("mode", "trinary")
    try:
        mode = MapMode(str(mode_raw).lower())
    except ValueError:
        raise FormatError(f"{yaml_path}: 'mode' must be trinary, scale or raw, "
                          f"got {mode_raw!r}") from None
    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    if not image_path.is_file():
        raise FormatError(f"{yaml_path}: image file {image_path} not found")
    colour, alpha = _read_image(image_path)
    trinary, grid, occupancy = _pixel_rules(colour, alpha, bool(negate_raw), occupied_thresh,
                                            free_thresh, mode)
    return MapServerMap(trinary=trinary, resolution=resolution,
                        origin=(float(origin[0]), float(origin[1]), float(origin[2])),
                        occupancy=occupancy, grid=grid, negate=bool(negate_raw),
                        occupied_thresh=occupied_thresh, free_thresh=free_thresh, mode=mode,
                        image_path=image_path)


def save_map(stem: str | Path, trinary: np.ndarray, resolution: float,
             origin: tuple = (0.0, 0.0, 0.0)) -> tuple[Path, Path]:
    """Write ``<stem>.pgm`` (P5: 254 free, 0 occupied, 205 unknown) and ``<stem>.yaml``.

    trinary: int8 [rows, cols], row 0 = lowest y; 100 occupied, 0 free, anything else
    unknown (values 1..99 count as occupied when >= 65, free when < 19.6, like map_saver).
    resolution [m/cell]; origin (x, y[, yaw]) of the lower-left corner [m, rad].
    Returns (pgm_path, yaml_path). map_server / nav2 reload it to the same trinary grid.
    """
    grid = np.asarray(trinary)
    if grid.ndim != 2 or grid.size == 0:
        raise FormatError(f"save_map {stem}: trinary must be a non-empty 2-D array, "
                          f"got shape {grid.shape}")
    if not (isinstance(resolution, int | float) and math.isfinite(resolution) and resolution > 0):
        raise FormatError(f"save_map {stem}: resolution must be > 0, got {resolution!r}")
    origin = tuple(float(v) for v in origin)
    if len(origin) == 2:
        origin = (*origin, 0.0)
    if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
        raise FormatError(f"save_map {stem}: origin must be finite (x, y[, yaw]), got {origin}")
    values = grid.astype(np.int16)
    pixels = np.full(values.shape, PGM_UNKNOWN, dtype=np.uint8)
    # map_saver's rule on the 0..100 scale
    pixels[(values >= 0) & (values <= int(SAVE_FREE_THRESH * 100))] = PGM_FREE
    pixels[values >= int(SAVE_OCCUPIED_THRESH * 100)] = PGM_OCCUPIED
    pixels = np.ascontiguousarray(pixels[::-1])  # image row 0 is the top
    stem = Path(stem)
    pgm_path = stem.with_name(stem.name + ".pgm")
    yaml_path = stem.with_name(stem.name + ".yaml")
    rows, cols = pixels.shape
    pgm_path.parent.mkdir(parents=True, exist_ok=True)
    pgm_path.write_bytes(b"P5\n# CREATOR: mrmap %r m/pix\n%d %d\n255\n"
                         % (float(resolution), cols, rows) + pixels.tobytes())
    yaml_path.write_text(
        f"image: {pgm_path.name}\n"
        "mode: trinary\n"
        f"resolution: {float(resolution)!r}\n"
        f"origin: [{origin[0]!r}, {origin[1]!r}, {origin[2]!r}]\n"
        "negate: 0\n"
        f"occupied_thresh: {SAVE_OCCUPIED_THRESH}\n"
        f"free_thresh: {SAVE_FREE_THRESH}\n")
    return pgm_path, yaml_path
