"""map_server YAML + PGM/PNG: round trips, hand-made images, negate, thresholds, bad files."""

import numpy as np
import pytest
from PIL import Image

from mrmap.protocol.errors import FormatError
from mrmap.protocol.mapserver import MapMode, load_map, parse_flat_yaml, save_map


def _write_yaml(path, image, **kw):
    fields = {"image": image, "resolution": 0.1, "origin": "[-1.5, 2.0, 0.0]", **kw}
    path.write_text("".join(f"{k}: {v}\n" for k, v in fields.items()))
    return path


def test_round_trip_save_load(tmp_path):
    rng = np.random.default_rng(3)
    grid = rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=(37, 53))
    pgm, yml = save_map(tmp_path / "sub" / "m", grid, 0.05, (-3.25, 4.5, 0.0))
    assert pgm.name == "m.pgm" and yml.name == "m.yaml"
    assert pgm.read_bytes().startswith(b"P5")
    m = load_map(yml)
    np.testing.assert_array_equal(m.trinary, grid)
    np.testing.assert_array_equal(m.grid, grid)
    assert m.resolution == 0.05 and m.origin == (-3.25, 4.5, 0.0)
    assert m.mode is MapMode.TRINARY and m.trinary.dtype == np.int8
    # the file holds map_saver's values, top row first
    raw = np.frombuffer(pgm.read_bytes()[-grid.size:], np.uint8).reshape(grid.shape)[::-1]
    assert set(np.unique(raw)) <= {0, 205, 254}
    np.testing.assert_array_equal(raw == 0, grid == 100)
    np.testing.assert_array_equal(raw == 254, grid == 0)


def test_row_zero_is_lowest_y(tmp_path):
    # image: top row black (occupied), bottom row white (free)
    img = np.full((4, 3), 255, np.uint8)
    img[0] = 0
    Image.fromarray(img).save(tmp_path / "a.png")
    m = load_map(_write_yaml(tmp_path / "a.yaml", "a.png"))
    assert (m.trinary[-1] == 100).all() and (m.trinary[0] == 0).all()


def test_hand_made_png_rgb_and_alpha(tmp_path):
    rgb = np.zeros((2, 3, 3), np.uint8)
    rgb[0, 0] = (255, 255, 255)  # free
    rgb[0, 1] = (0, 0, 0)  # occupied
    rgb[0, 2] = (205, 205, 205)  # unknown
    rgb[1, 0] = (255, 0, 255)  # mean 170 -> p = 0.333 -> unknown
    rgb[1, 1] = (255, 255, 0)  # mean 170
    rgb[1, 2] = (30, 30, 30)  # occupied
    Image.fromarray(rgb, "RGB").save(tmp_path / "c.png")
    m = load_map(_write_yaml(tmp_path / "c.yaml", "c.png"))
    expect_top = [0, 100, -1]
    expect_bottom = [-1, -1, 100]
    np.testing.assert_array_equal(m.trinary, [expect_bottom, expect_top])
    np.testing.assert_allclose(m.occupancy[1, 0], 0.0, atol=1e-6)
    # RGBA: trinary mode averages alpha in (white + transparent -> mean 191 -> unknown)
    rgba = np.full((1, 2, 4), 255, np.uint8)
    rgba[0, 1, 3] = 0
    Image.fromarray(rgba, "RGBA").save(tmp_path / "d.png")
    m = load_map(_write_yaml(tmp_path / "d.yaml", "d.png"))
    np.testing.assert_array_equal(m.trinary, [[0, -1]])
    # scale mode: a fully transparent pixel is unknown, an opaque one scaled
    rgba = np.full((1, 3, 4), 255, np.uint8)
    rgba[0, 0, 3] = 0
    rgba[0, 1, :3] = 128  # p = 0.498 -> between thresholds
    Image.fromarray(rgba, "RGBA").save(tmp_path / "e.png")
    m = load_map(_write_yaml(tmp_path / "e.yaml", "e.png", mode="scale"))
    assert m.grid[0, 0] == -1 and m.grid[0, 2] == 0
    p = (255 - 128) / 255
    assert m.grid[0, 1] == int(1 + 98 * (p - 0.196) / (0.65 - 0.196))
    assert m.trinary[0, 1] == -1


def test_negate_honoured(tmp_path):
    img = np.array([[0, 255, 128]], np.uint8)
    Image.fromarray(img).save(tmp_path / "n.png")
    plain = load_map(_write_yaml(tmp_path / "p.yaml", "n.png"))
    neg = load_map(_write_yaml(tmp_path / "q.yaml", "n.png", negate=1))
    np.testing.assert_array_equal(plain.trinary, [[100, 0, -1]])
    np.testing.assert_array_equal(neg.trinary, [[0, 100, -1]])
    np.testing.assert_allclose(neg.occupancy, img / 255.0, atol=1e-6)


def test_thresholds_honoured(tmp_path):
    # shades 200, 150, 100 -> p = 0.216, 0.412, 0.608
    img = np.array([[200, 150, 100]], np.uint8)
    Image.fromarray(img).save(tmp_path / "t.png")
    default = load_map(_write_yaml(tmp_path / "a.yaml", "t.png"))
    np.testing.assert_array_equal(default.trinary, [[-1, -1, -1]])
    tight = load_map(_write_yaml(tmp_path / "b.yaml", "t.png",
                                 occupied_thresh=0.5, free_thresh=0.3))
    np.testing.assert_array_equal(tight.trinary, [[0, -1, 100]])


def test_p2_ascii_pgm_with_comments_and_maxval(tmp_path):
    (tmp_path / "a.pgm").write_text("P2\n# comment\n3 2\n# another\n15\n15 0 7\n 0 15 15\n")
    m = load_map(_write_yaml(tmp_path / "a.yaml", "a.pgm"))
    np.testing.assert_array_equal(m.trinary, [[100, 0, 0], [0, 100, -1]])


def test_yaml_subset_parser():
    meta = parse_flat_yaml("image: 'my map.pgm'  # c\nresolution: 5e-2\norigin:\n- -1\n- 2.5\n"
                           "- 0\nnegate: false\n")
    assert meta == {"image": "my map.pgm", "resolution": 0.05, "origin": [-1, 2.5, 0],
                    "negate": False}


@pytest.mark.parametrize("fields, match", [
    ({"image": None}, "image"),
    ({"resolution": None}, "resolution"),
    ({"resolution": "abc"}, "resolution"),
    ({"resolution": "-0.1"}, "resolution"),
    ({"origin": "[1, 2]"}, "origin"),
    ({"origin": "[1, nan, 0]"}, "origin"),
    ({"mode": "fancy"}, "mode"),
    ({"negate": 2}, "negate"),
    ({"free_thresh": 0.9}, "free_thresh"),
    ({"image": "missing.pgm"}, "not found"),
])
def test_bad_yaml_refused(tmp_path, fields, match):
    save_map(tmp_path / "ok", np.zeros((2, 2), np.int8), 0.1)
    base = {"image": "ok.pgm", "resolution": 0.1, "origin": "[0, 0, 0]"}
    base.update(fields)
    text = "".join(f"{k}: {v}\n" for k, v in base.items() if v is not None)
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(FormatError, match=match) as info:
        load_map(tmp_path / "bad.yaml")
    assert "bad.yaml" in str(info.value)


@pytest.mark.parametrize("content", [b"P5\n3 2\n255\n\x00", b"P6\n1 1\n255\n\x00\x00\x00",
                                     b"P5\n3\n", b"P2\n2 1\n255\n1 x\n", b"P2\n1 1\n9\n10\n"])
def test_bad_pgm_refused(tmp_path, content):
    (tmp_path / "b.pgm").write_bytes(content)
    with pytest.raises(FormatError, match="b.pgm"):
        load_map(_write_yaml(tmp_path / "b.yaml", "b.pgm"))


def test_missing_yaml_and_bad_png(tmp_path):
    with pytest.raises(FormatError, match="nope.yaml"):
        load_map(tmp_path / "nope.yaml")
    (tmp_path / "x.png").write_bytes(b"not a png")
    with pytest.raises(FormatError, match="x.png"):
        load_map(_write_yaml(tmp_path / "x.yaml", "x.png"))
