"""ROS map_server files: round trip, map_server semantics, every malformed-file error; pictures."""

import re

import numpy as np
import pytest
from PIL import Image

from pfslam.maps import MapFormatError, OccupancyGrid, load_map, save_map, save_png
from pfslam.maps.occupancy import MAP_L_FREE, MAP_L_OCC

GOOD = """image: {image}
resolution: 0.1
origin: [-1.5, 2.25, 0.0]
negate: {negate}
occupied_thresh: {occ}
free_thresh: {free}
mode: {mode}
"""


def write_pgm(path, img, maxval=255, plain=False):
    h, w = img.shape
    if plain:
        body = "\n".join(" ".join(str(int(v)) for v in row) for row in img)
        path.write_text(f"P2\n# a comment\n{w} {h}\n{maxval}\n{body}\n")
    else:
        data = img.astype(">u2" if maxval > 255 else np.uint8).tobytes()
        path.write_bytes(f"P5\n# a comment\n{w} {h}\n{maxval}\n".encode() + data)


def write_map(tmp_path, img, *, negate=0, occ=0.65, free=0.196, mode="trinary", name="m.pgm", **kw):
    write_pgm(tmp_path / name, img, **kw)
    y = tmp_path / "m.yaml"
    y.write_text(GOOD.format(image=name, negate=negate, occ=occ, free=free, mode=mode))
    return y


def sample_grid():
    lo = np.zeros((5, 7), np.float32)
    lo[0, :] = -3.0  # free
    lo[4, 1] = 4.0  # occupied, top image row
    lo[2, 3] = 0.3  # in between the thresholds: saved as unknown
    lo[3, 5] = -0.5
    return OccupancyGrid(lo, 0.05, (-12.3456789012345, 7.1))


def test_round_trip(tmp_path):
    g = sample_grid()
    pgm, yml = save_map(g, tmp_path / "lab")
    assert pgm == tmp_path / "lab.pgm" and yml == tmp_path / "lab.yaml"
    raw = pgm.read_bytes()
    assert raw.startswith(b"P5\n")
    img = np.frombuffer(raw[-35:], np.uint8).reshape(5, 7)
    assert img[0, 1] == 0  # the top row is the largest y
    assert np.all(img[4] == 254) and img[2, 3] == 205 and img[1, 5] == 205
    assert "image: lab.pgm" in yml.read_text()
    back = load_map(yml)
    assert back.shape == g.shape and back.resolution == g.resolution
    assert np.array_equal(back.origin, g.origin)  # written with full precision
    assert np.array_equal(back.occupied_mask(), g.occupied_mask())
    assert np.array_equal(back.free_mask(), g.free_mask())
    assert np.array_equal(back.unknown_mask(), ~(g.occupied_mask() | g.free_mask()))
    assert back.log_odds[4, 1] == MAP_L_OCC and back.log_odds[0, 0] == MAP_L_FREE
    # a suffix on the stem is dropped; loading from another working directory works
    save_map(g, tmp_path / "sub.yaml")
    assert (tmp_path / "sub.pgm").exists() and (tmp_path / "sub.yaml").exists()


def test_trinary_semantics_thresholds_and_negate(tmp_path):
    # brightness c -> p = (255 - c) / 255: 0 -> 1, 100 -> 0.608, 205 -> 0.196, 230 -> 0.098, 254 -> 0.004
    img = np.array([[0, 100, 205, 230, 254]], np.uint8)
    g = load_map(write_map(tmp_path, img))
    assert g.log_odds[0].tolist() == [MAP_L_OCC, 0, 0, MAP_L_FREE, MAP_L_FREE]
    g = load_map(write_map(tmp_path, img, occ=0.6, free=0.2))
    assert g.log_odds[0].tolist() == [MAP_L_OCC, MAP_L_OCC, MAP_L_FREE, MAP_L_FREE, MAP_L_FREE]
    g = load_map(write_map(tmp_path, img, negate=1))  # white means occupied: p = c / 255
    assert g.log_odds[0].tolist() == [MAP_L_FREE, 0, MAP_L_OCC, MAP_L_OCC, MAP_L_OCC]
    g = load_map(write_map(tmp_path, img), l_occ=2.0, l_free=-1.0)
    assert g.log_odds[0].tolist() == [2.0, 0, 0, -1.0, -1.0]
    assert np.array_equal(g.origin, [-1.5, 2.25]) and g.resolution == 0.1


def test_rows_are_flipped(tmp_path):
    img = np.full((3, 2), 254, np.uint8)
    img[0, 1] = 0  # top right pixel
    g = load_map(write_map(tmp_path, img))
    assert g.occupied_mask()[2, 1] and g.occupied_mask().sum() == 1
    assert g.contains(g.cell_to_world([1, 2])) and g.cell_to_world([1, 2]) == pytest.approx([-1.35, 2.5])


def test_scale_and_raw_modes(tmp_path):
    img = np.array([[0, 100, 150, 254]], np.uint8)
    g = load_map(write_map(tmp_path, img, mode="scale"))
    p = (255 - 150) / 255
    pct = 1 + 98 * (p - 0.196) / (0.65 - 0.196)
    assert g.log_odds[0, 2] == pytest.approx(np.log(pct / (100 - pct)), abs=1e-6)
    assert g.log_odds[0, 0] == MAP_L_OCC and g.log_odds[0, 3] == MAP_L_FREE
    raw = np.array([[0, 30, 100, 255]], np.uint8)
    g = load_map(write_map(tmp_path, raw, mode="raw"))
    assert g.log_odds[0].tolist() == pytest.approx([MAP_L_FREE, np.log(0.3 / 0.7), MAP_L_OCC, 0.0], abs=1e-6)


def test_plain_and_16_bit_pgm(tmp_path):
    img = np.array([[0, 205, 254]])
    assert load_map(write_map(tmp_path, img, plain=True)).log_odds[0].tolist() == [MAP_L_OCC, 0, MAP_L_FREE]
    img16 = np.array([[0, 205 * 257, 65535]])
    g = load_map(write_map(tmp_path, img16, maxval=65535))
    assert g.log_odds[0].tolist() == [MAP_L_OCC, 0, MAP_L_FREE]


def test_png_images(tmp_path):
    rgb = np.zeros((2, 3, 3), np.uint8)
    rgb[0] = [[0, 0, 0], [254, 254, 254], [205, 205, 205]]
    rgb[1] = [[255, 0, 255], [30, 30, 30], [250, 255, 252]]  # averages 170, 30, 252
    Image.fromarray(rgb, "RGB").save(tmp_path / "c.png")
    (tmp_path / "m.yaml").write_text(GOOD.format(image="c.png", negate=0, occ=0.65, free=0.196,
                                                 mode="trinary"))
    g = load_map(tmp_path / "m.yaml")
    assert g.log_odds[1].tolist() == [MAP_L_OCC, MAP_L_FREE, 0]  # top row
    assert g.log_odds[0].tolist() == [0, MAP_L_OCC, MAP_L_FREE]
    rgba = np.zeros((1, 2, 4), np.uint8)
    rgba[0] = [[150, 150, 150, 255], [150, 150, 150, 0]]  # the transparent pixel is unknown in scale mode
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    (tmp_path / "m.yaml").write_text(GOOD.format(image="a.png", negate=0, occ=0.65, free=0.196, mode="scale"))
    g = load_map(tmp_path / "m.yaml")
    assert g.log_odds[0, 0] != 0 and g.log_odds[0, 1] == 0


def test_image_path_relative_to_yaml(tmp_path, monkeypatch):
    (tmp_path / "maps" / "img").mkdir(parents=True)
    write_pgm(tmp_path / "maps" / "img" / "x.pgm", np.array([[0, 254]], np.uint8))
    y = tmp_path / "maps" / "x.yaml"
    y.write_text(GOOD.format(image="img/x.pgm", negate=0, occ=0.65, free=0.196, mode="trinary"))
    monkeypatch.chdir(tmp_path)
    assert load_map("maps/x.yaml").shape == (1, 2)
    y.write_text(GOOD.format(image=str(tmp_path / "maps" / "img" / "x.pgm"), negate=0, occ=0.65, free=0.196,
                             mode="trinary"))
    assert load_map(y).shape == (1, 2)  # absolute image path


def test_yaml_comments_quotes_and_unknown_keys(tmp_path):
    write_pgm(tmp_path / "m.pgm", np.array([[0, 254]], np.uint8))
    (tmp_path / "m.yaml").write_text(
        "# a ROS map\n---\nimage: \"m.pgm\"  # quoted\nresolution: 0.05\norigin: [ 1.0, -2, 0 ]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nfoo: bar\n\n"
    )
    g = load_map(tmp_path / "m.yaml")  # mode defaults to trinary
    assert g.resolution == 0.05 and np.array_equal(g.origin, [1.0, -2.0]) and g.occupied_mask()[0, 0]


LINES = {
    "image": "image: m.pgm",
    "resolution": "resolution: 0.1",
    "origin": "origin: [0.0, 0.0, 0.0]",
    "negate": "negate: 0",
    "occupied_thresh": "occupied_thresh: 0.65",
    "free_thresh": "free_thresh: 0.196",
    "mode": "mode: trinary",
}


def yaml_with(tmp_path, **replace):
    write_pgm(tmp_path / "m.pgm", np.array([[0, 254]], np.uint8))
    lines = [replace.get(k, v) for k, v in LINES.items()]
    y = tmp_path / "m.yaml"
    y.write_text("\n".join(line for line in lines if line is not None) + "\n")
    return y


@pytest.mark.parametrize("field", list(LINES)[:6])
def test_missing_field(tmp_path, field):
    y = yaml_with(tmp_path, **{field: None})
    with pytest.raises(MapFormatError, match=f"field '{field}'.*missing") as e:
        load_map(y)
    assert str(y) in str(e.value) and e.value.field == field and e.value.path == str(y)


@pytest.mark.parametrize(
    "field, line, expected, found",
    [
        ("resolution", "resolution: abc", "positive number", "abc"),
        ("resolution", "resolution: -0.1", "positive number", "-0.1"),
        ("resolution", "resolution: 0", "positive number", "0"),
        ("resolution", "resolution: .nan", "positive number", ".nan"),
        ("origin", "origin: 1.0", r"\[x, y, yaw\]", "1.0"),
        ("origin", "origin: [1.0, 2.0]", r"\[x, y, yaw\]", r"\[1.0, 2.0\]"),
        ("origin", "origin: [a, 2.0, 0]", r"\[x, y, yaw\]", "a, 2.0"),
        ("origin", "origin: [1.0, 2.0, 0.3]", "yaw 0", "0.3"),
        ("negate", "negate: 2", "0 or 1", "2"),
        ("negate", "negate: yes", "0 or 1", "yes"),
        ("occupied_thresh", "occupied_thresh: 1.5", r"\[0, 1\]", "1.5"),
        ("free_thresh", "free_thresh: x", r"\[0, 1\]", "x"),
        ("free_thresh", "free_thresh: 0.7", "occupied_thresh", "0.7"),
        ("mode", "mode: fancy", "trinary, scale, raw", "fancy"),
        ("image", "image: ''", "image file name", "nothing"),
        ("image", "image: nothere.pgm", "image file", "no such file"),
    ],
)
def test_bad_values(tmp_path, field, line, expected, found):
    y = yaml_with(tmp_path, **{field: line})
    lineno = list(LINES).index(field) + 1
    pattern = f"^{re.escape(str(y))}:{lineno}: field '{field}': expected .*{expected}.*{found}"
    with pytest.raises(MapFormatError, match=pattern) as e:
        load_map(y)
    assert e.value.line == lineno


@pytest.mark.parametrize(
    "text, lineno, match",
    [
        ("image: m.pgm\nimage: n.pgm\n", 2, "first on line 1"),
        ("image: m.pgm\n  nested: 1\n", 2, "indented"),
        ("image: m.pgm\njust some words\n", 2, "expected 'key: value'"),
        ("image:m.pgm\n", 1, "expected 'key: value'"),
    ],
)
def test_malformed_yaml_lines(tmp_path, text, lineno, match):
    y = tmp_path / "m.yaml"
    y.write_text(text)
    with pytest.raises(MapFormatError, match=match) as e:
        load_map(y)
    assert e.value.line == lineno and str(e.value).startswith(f"{y}:{lineno}:")


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(MapFormatError, match="no such file"):
        load_map(tmp_path / "none.yaml")
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00image")
    with pytest.raises(MapFormatError, match="UTF-8"):
        load_map(tmp_path / "bin.yaml")
    assert issubclass(MapFormatError, ValueError)


@pytest.mark.parametrize(
    "content, match",
    [
        (b"P6\n1 1\n255\n\x00\x00\x00", "P2 or P5"),
        (b"P5\n2 2\n255\n\x00\x00\x00", "truncated"),
        (b"P5\n2 x\n255\n\x00\x00\x00\x00", "integer width"),
        (b"P5\n0 2\n255\n", "width, height >= 1"),
        (b"P5\n2", "end of the file"),
        (b"P2\n2 1\n10\n3 11\n", "maxval 10"),
        (b"P2\n2 1\n10\n3\n", "truncated"),
    ],
)
def test_bad_pgm(tmp_path, content, match):
    y = yaml_with(tmp_path)
    (tmp_path / "m.pgm").write_bytes(content)
    with pytest.raises(MapFormatError, match=match) as e:
        load_map(y)
    assert str(tmp_path / "m.pgm") in str(e.value)


def test_bad_png(tmp_path):
    y = yaml_with(tmp_path, image="image: m.png")
    (tmp_path / "m.png").write_bytes(b"not a png")
    with pytest.raises(MapFormatError, match="readable image"):
        load_map(y)


def test_save_png(tmp_path):
    lo = np.zeros((20, 30), np.float32)
    lo[:, :10] = -5.0
    lo[5, 20] = 5.0
    g = OccupancyGrid(lo, 0.1, (0.0, 0.0))
    out = save_png(g, tmp_path / "m.png", scale=2)
    im = np.asarray(Image.open(out).convert("RGB"))
    assert im.shape == (40, 60, 3)
    # grey level 255 (1 - p): l = -5 -> 253, l = 5 -> 2, unknown -> 128; north (+y) up
    assert np.all(im[0, 0] == 253) and np.all(im[(19 - 5) * 2, 40] == 2) and np.all(im[0, 50] == 128)
    assert np.all(im[(19 - 5) * 2 + 1, 41] == 2) and np.all(im[(19 - 5) * 2 + 2, 40] == 128)
    out = save_png(g, tmp_path / "t.png", trajectory=np.array([[0.5, 1.0, 0.0], [2.5, 1.0, 0.0]]), scale=4)
    im = np.asarray(Image.open(out).convert("RGB")).astype(int)
    red = (im[..., 0] > 150) & (im[..., 1] < 80) & (im[..., 2] < 80)
    rows = np.nonzero(red)[0]
    assert red.sum() > 50 and abs(rows.mean() - (20 - 10) * 4) < 3  # the line y = 1.0 m
    assert Image.open(save_png(g, tmp_path / "d.png")).size == (30 * 16, 20 * 16)  # default: >= 800 px or x16
    with pytest.raises(ValueError, match="trajectory"):
        save_png(g, tmp_path / "x.png", trajectory=np.zeros((3, 4)))


# ------------------------------------------------------------------ block and flow YAML styles

BLOCK = """image: m.pgm
resolution: 0.05
origin:   # x, y, yaw
  - -10.0
  # a comment between items
  - -.5
  - 0.0
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
"""
FLOW = "{image: m.pgm, resolution: 0.05, origin: [-10.0, -0.5, 0], negate: 0, occupied_thresh: 0.65, " \
    "free_thresh: 0.196, mode: trinary}  # map_server's flow style\n"


@pytest.mark.parametrize(
    "text",
    [
        BLOCK,
        BLOCK.replace("  - ", "- "),  # block sequence items at the key's indentation (valid YAML)
        "---\n" + FLOW,
        '{"image": "m.pgm", \'resolution\': 0.05, origin: [ -10.0, -0.5, 0.0 ], negate: 0, '
        "occupied_thresh: 0.65, free_thresh: 0.196,}\n",  # quoted keys, a trailing comma
    ],
)
def test_block_sequence_and_flow_mapping(tmp_path, text):
    write_pgm(tmp_path / "m.pgm", np.array([[0, 254]], np.uint8))
    (tmp_path / "m.yaml").write_text(text)
    g = load_map(tmp_path / "m.yaml")
    assert g.resolution == 0.05 and np.array_equal(g.origin, [-10.0, -0.5])
    assert g.occupied_mask()[0, 0] and g.free_mask()[0, 1]


def test_block_and_flow_maps_read_alike(tmp_path):
    write_pgm(tmp_path / "m.pgm", np.array([[0, 205, 254]], np.uint8))
    (tmp_path / "a.yaml").write_text(BLOCK)
    (tmp_path / "b.yaml").write_text(FLOW)
    a, b = load_map(tmp_path / "a.yaml"), load_map(tmp_path / "b.yaml")
    assert np.array_equal(a.log_odds, b.log_odds) and np.array_equal(a.origin, b.origin)


@pytest.mark.parametrize(
    "text, lineno, match",
    [
        # the checks of the values still apply, on the key's line (block) or the mapping's line (flow)
        (BLOCK.replace("  - 0.0\n", ""), 3, r"field 'origin': expected a list \[x, y, yaw\].*\[-10.0, -.5\]"),
        (BLOCK.replace("  - 0.0", "  - 0.3"), 3, "field 'origin': expected yaw 0"),
        (BLOCK.replace("  - -.5", "  - a"), 3, r"field 'origin': expected a list \[x, y, yaw\]"),
        (BLOCK.replace("resolution: 0.05", "resolution:\n  - 0.05"), 2, "'resolution': expected a positive"),
        (FLOW.replace("0.05", "abc"), 1, "field 'resolution': expected a positive number, found 'abc'"),
        (FLOW.replace("negate: 0", "negate: 2"), 1, "field 'negate': expected 0 or 1, found '2'"),
        (FLOW.replace("origin: [-10.0, -0.5, 0], ", ""), 0, "field 'origin': expected this field.*missing"),
        # what the small reader does not take
        (BLOCK.replace("  - -.5", "  - a: 1"), 6, "field 'origin': expected a number or a word.*nested"),
        (BLOCK.replace("  - -.5", "  - - 1"), 6, "nested YAML is not supported"),
        (BLOCK.replace("  - -.5", "  - [1, 2]"), 6, "nested YAML is not supported"),
        (BLOCK.replace("  - -.5", "  -"), 6, "list item, found nothing"),
        (BLOCK.replace("  - -.5", "    - -.5"), 6, "indented alike"),
        (BLOCK.replace("  - -10.0", "  x: 1"), 4, "indented"),
        ("image: m.pgm\n- 1\n", 2, "expected 'key: value', found '- 1'"),
        ("{image: m.pgm,\n resolution: 0.05}\n", 1, "one-line flow mapping"),
        ("{image: m.pgm, origin: {x: 1}}\n", 1, "nested mapping"),
        ("{image m.pgm}\n", 1, "expected 'key: value' items"),
        ("{image:m.pgm}\n", 1, "expected 'key: value' items"),
        ("{image: m.pgm, image: n.pgm}\n", 1, "field 'image': expected each field once"),
        ("{image: m.pgm, origin: [1, 2}\n", 1, "unclosed bracket"),
        ("{image: m.pgm}\nresolution: 0.1\n", 2, "nothing after the flow mapping on line 1"),
        ("image: m.pgm\n{resolution: 0.1}\n", 2, "must be the whole document"),
    ],
)
def test_block_and_flow_errors(tmp_path, text, lineno, match):
    write_pgm(tmp_path / "m.pgm", np.array([[0, 254]], np.uint8))
    y = tmp_path / "m.yaml"
    y.write_text(text)
    with pytest.raises(MapFormatError, match=match) as e:
        load_map(y)
    assert e.value.line == lineno and str(e.value).startswith(f"{y}:{lineno}:" if lineno else f"{y}:")
