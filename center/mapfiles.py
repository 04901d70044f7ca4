"""The center's files: the map as ROS map_server PGM + YAML plus a PNG preview, and a tile
snapshot (every tile's log-odds and version) from which a TileStore is rebuilt exactly.

Files are written to a temporary name and renamed, so a reader never sees half a file.
"""

from __future__ import annotations

import os
from pathlib import Path

import msgpack
import numpy as np
from PIL import Image

from mrmap.mapping.grid import TileStore, to_occupancy_int8
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.mapserver import PGM_UNKNOWN, save_map

from .errors import CenterError

SNAPSHOT_NAME = "tiles.msgpack"
_SNAPSHOT_VERSION = 1


def save_map_files(store: TileStore, out_dir: Path, stem: str = "map") -> list[Path]:
    """Write <stem>.pgm, <stem>.yaml and <stem>.png of level 0 into out_dir; returns the paths
    (nothing is written while the map is empty)."""
    logodds, (x0, y0) = store.dense(0)
    if logodds.size == 0:
        return []
    out_dir.mkdir(parents=True, exist_ok=True)
    trinary = to_occupancy_int8(logodds)
    tmp_stem = out_dir / f".{stem}.tmp"
    pgm, yaml = save_map(tmp_stem, trinary, store.geometry.resolution, (x0, y0, 0.0))
    # the YAML names its image: rewrite it for the final name before renaming
    yaml.write_text(yaml.read_text().replace(pgm.name, f"{stem}.pgm"))
    final_pgm, final_yaml = out_dir / f"{stem}.pgm", out_dir / f"{stem}.yaml"
    os.replace(pgm, final_pgm)
    os.replace(yaml, final_yaml)
    png = out_dir / f"{stem}.png"
    tmp_png = out_dir / f".{stem}.tmp.png"
    Image.fromarray(_preview_pixels(trinary)).save(tmp_png)
    os.replace(tmp_png, png)
    return [final_pgm, final_yaml, png]


def _preview_pixels(trinary: np.ndarray) -> np.ndarray:
    """Greyscale image rows top = highest y: white free, black occupied, grey unknown."""
    p = np.full(trinary.shape, PGM_UNKNOWN, dtype=np.uint8)
    known = trinary >= 0
    p[known] = (255 - (trinary[known].astype(np.int16) * 255) // 100).astype(np.uint8)
    return np.ascontiguousarray(p[::-1])


def save_snapshot(store: TileStore, path: Path) -> Path:
    """Write every tile (level, tx, ty, version, float32 log-odds) of the store to path."""
    g = store.geometry
    tiles = []
    for lv, tx, ty in store.all_tiles():
        data, version = store.tile(lv, tx, ty)
        tiles.append([lv, tx, ty, version, np.ascontiguousarray(data, "<f4").tobytes()])
    doc = {"v": _SNAPSHOT_VERSION, "resolution": g.resolution, "levels": g.levels,
           "tile_size": g.tile_size, "map_version": store.map_version, "tiles": tiles}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(msgpack.packb(doc, use_bin_type=True))
    os.replace(tmp, path)
    return path


def load_snapshot(path: str | Path) -> TileStore:
    """Rebuild a TileStore from save_snapshot's file (same tiles, data and versions)."""
    path = Path(path)
    try:
        doc = msgpack.unpackb(path.read_bytes(), raw=False)
        geometry = TileGeometry(float(doc["resolution"]), int(doc["levels"]),
                                int(doc["tile_size"]))
        store = TileStore(geometry)
        t = geometry.tile_size
        for lv, tx, ty, version, data in doc["tiles"]:
            arr = np.frombuffer(data, dtype="<f4").reshape(t, t).astype(np.float32)
            store.put_tile(int(lv), int(tx), int(ty), arr, int(version))
        store.map_version = int(doc["map_version"])
        return store
    except (OSError, ValueError, KeyError, TypeError, msgpack.UnpackException) as e:
        raise CenterError(f"tile snapshot {path}: unreadable ({e})") from e
