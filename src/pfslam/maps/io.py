"""Reading and writing occupancy grids: ROS map_server files and pictures.

The ROS ``map_server`` format (http://wiki.ros.org/map_server, "Map format") is a YAML file
naming an image and saying how to read it::

    image: lab.pgm            # relative to the YAML file (or absolute)
    resolution: 0.05          # metres per pixel
    origin: [-12.0, -8.5, 0.0]  # world pose of the lower-left pixel: x, y, yaw (yaw must be 0 here)
    negate: 0                 # 1: white means occupied
    occupied_thresh: 0.65     # p > occupied_thresh -> occupied
    free_thresh: 0.196        # p < free_thresh -> free
    mode: trinary             # optional: trinary (default), scale or raw

A pixel of brightness ``c`` (0..255, averaged over colour channels) has occupancy
``p = (255 - c) / 255`` (``c -> 255 - c`` first when ``negate``).  ``trinary``: occupied / free /
unknown by the thresholds; ``scale``: in between the thresholds the occupancy value
``1 + 98 (p - free_thresh) / (occupied_thresh - free_thresh)`` percent is kept (fully transparent
pixels are unknown); ``raw``: the pixel value itself is the occupancy in percent (values above 100
are unknown).  The top image row is the largest y.

:func:`save_map` writes trinary maps (occupied 0, free 254, unknown 205) as binary PGM (P5).
The YAML reader is a small one for this flat format (``key: value`` lines, a list as ``[a, b, c]`` or
as a block sequence of ``- a`` lines, or the whole mapping in flow style ``{key: value, ...}`` on one
line, as map_server and other tools write them); errors name the file, the line and the field, what was
expected and what was found (:class:`MapFormatError`).
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .occupancy import MAP_L_FREE, MAP_L_OCC, OccupancyGrid

__all__ = ["MapFormatError", "load_map", "save_map", "save_png"]

_REQUIRED = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
_MODES = ("trinary", "scale", "raw")
_KEY_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_\-]*)\s*:(\s+(.*))?$")


class MapFormatError(ValueError):
    """A map file (YAML or image) that cannot be read.

    Attributes
    ----------
    path : str
        The offending file.
    line : int
        1-based line number in that file, 0 when not about one line.
    field : str or None
        The YAML field concerned, if any.
    """

    def __init__(self, path: str | os.PathLike, message: str, *, line: int = 0, field: str | None = None):
        self.path = str(path)
        self.line = int(line)
        self.field = field
        where = f"{self.path}:{self.line}" if self.line else self.path
        what = f"field '{field}': " if field else ""
        super().__init__(f"{where}: {what}{message}")


# ---------------------------------------------------------------------------------------------
# YAML (the flat subset map files use)
# ---------------------------------------------------------------------------------------------


def _strip_comment(s: str) -> str:
    quote = None
    for i, ch in enumerate(s):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or s[i - 1] in " \t"):
            return s[:i].rstrip()
    return s.rstrip()


def _unquote(s: str) -> str:
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "'\"":
        return s[1:-1]
    return s


def _split_flow(s: str, path: str, lineno: int, what: str) -> list[str]:
    """The comma-separated items of a flow collection's inside ``s`` (quotes and brackets respected)."""
    items: list[str] = []
    depth = 0
    quote = None
    start = 0
    for i, ch in enumerate(s):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"" and s[:i].rstrip()[-1:] in ("", ",", ":", "[", "{"):
            quote = ch  # a quoted scalar (a quote inside a plain scalar is just a character)
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
            if depth < 0:
                raise MapFormatError(path, f"expected {what}, found an unmatched {ch!r}", line=lineno)
        elif ch == "," and depth == 0:
            items.append(s[start:i].strip())
            start = i + 1
    if quote or depth:
        raise MapFormatError(path, f"expected {what}, found an unclosed {'quote' if quote else 'bracket'}",
                             line=lineno)
    items.append(s[start:].strip())
    if items and not items[-1] and len(items) > 1:
        items.pop()  # a trailing comma is allowed
    return items


_FLOW_KEY_RE = re.compile(r"""^(?:"([^"]*)"|'([^']*)'|([A-Za-z_][A-Za-z0-9_\-]*))\s*:(.*)$""", re.S)


def _parse_flow_mapping(line: str, lineno: int, path: str) -> dict[str, tuple[str, int]]:
    """``{key: value, ...}`` on one line (the values scalars or flow sequences ``[...]``)."""
    what = "a one-line flow mapping '{key: value, ...}'"
    s = line.strip()
    if not s.endswith("}"):
        raise MapFormatError(path, f"expected {what} ending in '}}' on the same line, found {s!r}",
                             line=lineno)
    out: dict[str, tuple[str, int]] = {}
    inner = s[1:-1].strip()
    if not inner:
        return out
    for item in _split_flow(inner, path, lineno, what):
        m = _FLOW_KEY_RE.match(item)
        # an unquoted key needs a blank (or nothing) after its ':'
        if not m or (m.group(3) is not None and m.group(4) and m.group(4)[0] not in " \t"):
            raise MapFormatError(path, f"expected 'key: value' items in {what}, found {item!r}",
                                 line=lineno)
        key = next(g for g in m.groups()[:3] if g is not None)
        value = m.group(4).strip()
        if value.startswith("{"):
            raise MapFormatError(path, f"expected a number, a word or a list [...], found the nested "
                                 f"mapping {value!r} (nested YAML is not supported)", line=lineno, field=key)
        if key in out:
            raise MapFormatError(path, "expected each field once, found it again in the same mapping",
                                 line=lineno, field=key)
        out[key] = (value, lineno)
    return out


_ITEM_RE = re.compile(r"^([ \t]*)-(?:[ \t]+(.*))?$")


def _parse_yaml(text: str, path: str) -> dict[str, tuple[str, int]]:
    """``key -> (raw value, line)`` of a flat YAML mapping.

    Accepted: ``key: value`` lines (the value a scalar or a flow sequence ``[a, b, c]``), a key with an
    empty value followed by a block sequence (``- a`` lines, indented or not), which is returned as the
    flow sequence ``"[a, b, c]"`` on the key's line, and a whole document that is one flow mapping
    ``{key: value, ...}`` on one line.  Anything else (nested mappings, multi-line flow collections)
    is a :class:`MapFormatError` naming the line.
    """
    out: dict[str, tuple[str, int]] = {}
    flow_line = 0  # the line of a flow-mapping document
    seq_key: str | None = None  # the key whose block sequence is being read
    seq_items: list[str] = []
    seq_indent: str | None = None

    def end_sequence() -> None:
        nonlocal seq_key, seq_items, seq_indent
        if seq_key is not None and seq_items:
            out[seq_key] = ("[" + ", ".join(seq_items) + "]", out[seq_key][1])
        seq_key, seq_items, seq_indent = None, [], None

    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = _strip_comment(raw.lstrip("\ufeff"))
        if not line.strip() or line.strip() in ("---", "..."):
            continue
        if flow_line:
            raise MapFormatError(path, f"expected nothing after the flow mapping on line {flow_line}, "
                                 f"found {line.strip()!r}", line=lineno)
        item = _ITEM_RE.match(line)
        if item and seq_key is not None:
            indent, value = item.group(1), (item.group(2) or "").strip()
            if seq_indent is None:
                seq_indent = indent
            elif indent != seq_indent:
                raise MapFormatError(path, f"expected the items of '{seq_key}' indented alike, found "
                                     f"{line.strip()!r} indented differently", line=lineno, field=seq_key)
            nested = value[:1] in ("[", "{") or value == "-" or value.startswith("- ") or _KEY_RE.match(value)
            if not value:
                raise MapFormatError(path, "expected a number or a word as a list item, found nothing",
                                     line=lineno, field=seq_key)
            if nested:
                raise MapFormatError(path, f"expected a number or a word as a list item, found "
                                     f"{value!r} (nested YAML is not supported)", line=lineno, field=seq_key)
            seq_items.append(value)
            continue
        end_sequence()
        if line.lstrip().startswith("{"):
            if out:
                raise MapFormatError(path, f"expected 'key: value' (a flow mapping must be the whole "
                                     f"document), found {line.strip()!r}", line=lineno)
            out = _parse_flow_mapping(line, lineno, path)
            flow_line = lineno
            continue
        if line[0] in " \t":
            raise MapFormatError(path, f"expected 'key: value' at the start of the line, found indented "
                                 f"text {line.strip()!r} (nested YAML is not supported)", line=lineno)
        m = _KEY_RE.match(line)
        if not m:
            raise MapFormatError(path, f"expected 'key: value', found {line.strip()!r}", line=lineno)
        key, value = m.group(1), (m.group(3) or "").strip()
        if key in out:
            raise MapFormatError(path, f"expected each field once, found it again (first on line "
                                 f"{out[key][1]})", line=lineno, field=key)
        out[key] = (value, lineno)
        if not value:
            seq_key = key  # a block sequence may follow
    end_sequence()
    return out


def _get_float(fields, key, path, *, lo=None, hi=None, positive=False) -> float:
    raw, line = fields[key]
    try:
        v = float(_unquote(raw))
    except ValueError:
        v = math.nan
    ok = math.isfinite(v) and (not positive or v > 0) and (lo is None or v >= lo) and (hi is None or v <= hi)
    if not ok:
        if positive:
            want = "a positive number"
        elif lo is not None and hi is not None:
            want = f"a number in [{lo:g}, {hi:g}]"
        else:
            want = "a number"
        raise MapFormatError(path, f"expected {want}, found {raw!r}", line=line, field=key)
    return v


def _get_origin(fields, path) -> tuple[float, float]:
    raw, line = fields["origin"]
    s = raw.strip()
    expected = "a list [x, y, yaw] of 3 numbers"
    if not (s.startswith("[") and s.endswith("]")):
        raise MapFormatError(path, f"expected {expected}, found {raw!r}", line=line, field="origin")
    parts = [p.strip() for p in s[1:-1].split(",")]
    try:
        vals = [float(_unquote(p)) for p in parts]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise MapFormatError(path, f"expected {expected}, found {raw!r}", line=line, field="origin")
    if abs(vals[2]) > 1e-12:
        raise MapFormatError(path, f"expected yaw 0 (rotated maps are not supported), found {parts[2]!r}",
                             line=line, field="origin")
    return vals[0], vals[1]


def _read_pgm(path: Path) -> NDArray[np.float64]:
    """PGM P2 (plain) or P5 (binary) -> brightness (h, w) scaled to 0..255."""
    data = path.read_bytes()
    pos = 0
    tokens: list[bytes] = []
    # header: magic, width, height, maxval, with '#' comments, then one whitespace byte
    while len(tokens) < 4:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if pos < len(data) and data[pos : pos + 1] == b"#":
            while pos < len(data) and data[pos : pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        start = pos
        while pos < len(data) and not data[pos : pos + 1].isspace() and data[pos : pos + 1] != b"#":
            pos += 1
        if start == pos:
            raise MapFormatError(path, "expected a PGM header (magic, width, height, maxval), found the "
                                 "end of the file")
        tokens.append(data[start:pos])
    magic = tokens[0]
    if magic not in (b"P2", b"P5"):
        raise MapFormatError(path, f"expected a greyscale PGM (magic P2 or P5), found {magic[:8]!r}")
    try:
        w, h, maxval = (int(t) for t in tokens[1:4])
    except ValueError:
        raise MapFormatError(path, f"expected integer width, height and maxval in the PGM header, "
                             f"found {b' '.join(tokens[1:4])!r}") from None
    if w < 1 or h < 1 or not 1 <= maxval <= 65535:
        raise MapFormatError(path, f"expected width, height >= 1 and 1 <= maxval <= 65535, found "
                             f"{w} x {h}, maxval {maxval}")
    if magic == b"P5":
        pos += 1  # the single whitespace byte after maxval
        nbytes = 1 if maxval < 256 else 2
        need = w * h * nbytes
        body = data[pos : pos + need]
        if len(body) < need:
            raise MapFormatError(path, f"expected {need} bytes of pixel data for {w} x {h} pixels, found "
                                 f"{len(body)} (truncated file)")
        img = np.frombuffer(body, dtype=np.uint8 if nbytes == 1 else ">u2").reshape(h, w)
    else:
        words = data[pos:].split()
        if len(words) < w * h:
            raise MapFormatError(path, f"expected {w * h} pixel values for {w} x {h} pixels, found "
                                 f"{len(words)} (truncated file)")
        try:
            img = np.array([int(x) for x in words[: w * h]], dtype=np.int64).reshape(h, w)
        except ValueError:
            raise MapFormatError(path, "expected integer pixel values in a plain (P2) PGM") from None
    if img.max() > maxval:
        raise MapFormatError(path, f"expected pixel values <= maxval {maxval}, found {int(img.max())}")
    return img.astype(np.float64) * (255.0 / maxval)


def _read_image(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Brightness (h, w) in 0..255 averaged over colour channels, and alpha (h, w) or None."""
    if path.suffix.lower() == ".pgm":
        return _read_pgm(path), None
    try:
        from PIL import Image
    except ImportError as e:  # pragma: no cover - Pillow is a dependency
        raise MapFormatError(path, "reading this image type needs Pillow (pip install pillow)") from e
    try:
        with Image.open(path) as im:
            im.load()
            mode = im.mode
            if mode == "P":
                im = im.convert("RGBA" if "transparency" in im.info else "RGB")
                mode = im.mode
            elif mode == "1":
                im = im.convert("L")
                mode = "L"
            arr = np.asarray(im)
    except (OSError, ValueError) as e:
        raise MapFormatError(path, f"expected a readable image, found an error: {e}") from None
    if mode in ("I;16", "I;16B", "I;16L", "I"):
        return arr.astype(np.float64) * (255.0 / 65535.0), None
    if mode == "L":
        return arr.astype(np.float64), None
    if mode == "LA":
        return arr[..., 0].astype(np.float64), arr[..., 1].astype(np.float64)
    if mode == "RGB":
        return arr.astype(np.float64).mean(axis=-1), None
    if mode == "RGBA":
        return arr[..., :3].astype(np.float64).mean(axis=-1), arr[..., 3].astype(np.float64)
    raise MapFormatError(path, f"expected a greyscale or colour image, found image mode {mode!r}")


def load_map(
    yaml_path: str | os.PathLike, *, l_occ: float = MAP_L_OCC, l_free: float = MAP_L_FREE
) -> OccupancyGrid:
    """Read a ROS map_server map (YAML + image) into an :class:`OccupancyGrid`.

    Parameters
    ----------
    yaml_path : path
        The YAML file; its ``image`` is looked up relative to the YAML file's folder.
    l_occ, l_free : float
        Log odds given to occupied and free cells.  Unknown cells get 0.  Intermediate values
        (``scale`` and ``raw`` modes) become ``logit(percent / 100)`` clipped to ``[l_free, l_occ]``.

    Returns
    -------
    OccupancyGrid
        Row 0 of the grid is the bottom (last) image row; ``origin`` is the YAML's ``origin[:2]``.

    Raises
    ------
    MapFormatError
        A missing or malformed field, a missing or unreadable image.
    """
    ypath = Path(yaml_path)
    try:
        text = ypath.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapFormatError(ypath, "expected a map YAML file, found no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MapFormatError(ypath, f"expected a readable UTF-8 text file, found an error: {e}") from None
    fields = _parse_yaml(text, str(ypath))
    for key in _REQUIRED:
        if key not in fields:
            raise MapFormatError(ypath, "expected this field (required by map_server), found it missing",
                                 field=key)
    image_raw, image_line = fields["image"]
    image = _unquote(image_raw)
    if not image:
        raise MapFormatError(ypath, "expected an image file name, found nothing", line=image_line,
                             field="image")
    resolution = _get_float(fields, "resolution", ypath, positive=True)
    x0, y0 = _get_origin(fields, ypath)
    neg_raw, neg_line = fields["negate"]
    if _unquote(neg_raw) not in ("0", "1"):
        raise MapFormatError(ypath, f"expected 0 or 1, found {neg_raw!r}", line=neg_line, field="negate")
    negate = _unquote(neg_raw) == "1"
    occ_th = _get_float(fields, "occupied_thresh", ypath, lo=0.0, hi=1.0)
    free_th = _get_float(fields, "free_thresh", ypath, lo=0.0, hi=1.0)
    if free_th > occ_th:
        raw, line = fields["free_thresh"]
        raise MapFormatError(ypath, f"expected a value <= occupied_thresh ({occ_th:g}), found {raw!r}",
                             line=line, field="free_thresh")
    mode = "trinary"
    if "mode" in fields:
        mode_raw, mode_line = fields["mode"]
        mode = _unquote(mode_raw)
        if mode not in _MODES:
            raise MapFormatError(ypath, f"expected one of {', '.join(_MODES)}, found {mode_raw!r}",
                                 line=mode_line, field="mode")
    ipath = Path(image)
    if not ipath.is_absolute():
        ipath = ypath.parent / ipath
    if not ipath.is_file():
        raise MapFormatError(ypath, f"expected an image file at {str(ipath)!r}, found no such file",
                             line=image_line, field="image")
    c, alpha = _read_image(ipath)
    if negate:
        c = 255.0 - c
    lo = np.zeros(c.shape, np.float32)
    if mode == "raw":
        v = np.rint(c)
        known = v <= 100
        with np.errstate(divide="ignore", invalid="ignore"):
            lv = np.log(v) - np.log(100.0 - v)
        lo[known] = np.clip(lv[known], l_free, l_occ)
    else:
        p = (255.0 - c) / 255.0
        occ = p > occ_th
        free = p < free_th
        lo[free] = l_free
        lo[occ] = l_occ
        if mode == "scale" and occ_th > free_th:
            mid = ~(occ | free)
            if alpha is not None:
                mid &= alpha > 0
            pct = 1.0 + 98.0 * (p - free_th) / (occ_th - free_th)
            lo[mid] = np.clip(np.log(pct[mid]) - np.log(100.0 - pct[mid]), l_free, l_occ)
    return OccupancyGrid(lo[::-1].copy(), resolution, (x0, y0))


def _stem(path_stem: str | os.PathLike) -> Path:
    p = Path(path_stem)
    if p.suffix.lower() in (".pgm", ".yaml", ".yml", ".png"):
        p = p.with_suffix("")
    return p


def save_map(grid: OccupancyGrid, path_stem: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``<stem>.pgm`` and ``<stem>.yaml`` in ROS map_server format (trinary).

    Cells with ``p > 0.65`` are written as occupied (0), ``p < 0.196`` as free (254), all others
    as unknown (205); :func:`load_map` reads them back as such.

    Parameters
    ----------
    grid : OccupancyGrid
    path_stem : path
        Output path without extension (a ``.pgm``/``.yaml`` suffix is dropped).  The folder must exist.

    Returns
    -------
    (pgm_path, yaml_path) : tuple of Path
    """
    stem = _stem(path_stem)
    pgm = stem.with_name(stem.name + ".pgm")
    yml = stem.with_name(stem.name + ".yaml")
    H, W = grid.shape
    img = np.full((H, W), 205, np.uint8)
    img[grid.free_mask(0.196)] = 254
    img[grid.occupied_mask(0.65)] = 0
    header = f"P5\n# pfslam occupancy grid, resolution {grid.resolution!r} m\n{W} {H}\n255\n".encode("ascii")
    pgm.write_bytes(header + np.ascontiguousarray(img[::-1]).tobytes())
    x0, y0 = (float(v) for v in grid.origin)
    yml.write_text(
        f"image: {pgm.name}\n"
        f"resolution: {float(grid.resolution)!r}\n"
        f"origin: [{x0!r}, {y0!r}, 0.0]\n"
        "negate: 0\n"
        "occupied_thresh: 0.65\n"
        "free_thresh: 0.196\n"
        "mode: trinary\n",
        encoding="utf-8",
    )
    return pgm, yml


def save_png(
    grid: OccupancyGrid,
    path: str | os.PathLike,
    *,
    trajectory: ArrayLike | None = None,
    scale: int | None = None,
) -> Path:
    """Save a picture of the map for people.

    Grey level ``255 (1 - p)``: free white, occupied black, unknown (p = 0.5) mid grey.  North (+y)
    is up.

    Parameters
    ----------
    grid : OccupancyGrid
    path : path
        Output file (PNG).
    trajectory : array_like, shape (T, 2) or (T, 3), optional
        World positions drawn as a red line, with a green dot at the start.
    scale : int, optional
        Pixels per cell; by default the smallest that makes the longer side at least 800 pixels
        (at most 16).

    Returns
    -------
    Path
    """
    from PIL import Image, ImageDraw

    H, W = grid.shape
    if scale is None:
        scale = int(min(16, max(1, math.ceil(800 / max(H, W)))))
    scale = int(scale)
    if scale < 1:
        raise ValueError(f"scale: expected a positive integer, got {scale!r}")
    grey = np.rint(255.0 * (1.0 - grid.probability()))[::-1].astype(np.uint8)
    rgb = np.repeat(grey[:, :, None], 3, axis=2)
    im = Image.fromarray(np.ascontiguousarray(rgb), "RGB")
    if scale > 1:
        im = im.resize((W * scale, H * scale), Image.Resampling.NEAREST)
    if trajectory is not None:
        tr = np.asarray(trajectory, dtype=np.float64)
        if tr.ndim != 2 or tr.shape[1] not in (2, 3):
            raise ValueError(f"trajectory: expected shape (T, 2) or (T, 3), got {tr.shape}")
        tr = tr[np.all(np.isfinite(tr[:, :2]), axis=1)]
        if len(tr):
            u = (tr[:, 0] - grid.origin[0]) / grid.resolution * scale
            v = (H - (tr[:, 1] - grid.origin[1]) / grid.resolution) * scale
            draw = ImageDraw.Draw(im)
            pts = list(zip(u.tolist(), v.tolist()))
            width = max(1, scale // 2, max(H, W) * scale // 400)
            if len(pts) > 1:
                draw.line(pts, fill=(220, 30, 30), width=width)
            rad = 2 * width + 1
            (u0, v0) = pts[0]
            draw.ellipse((u0 - rad, v0 - rad, u0 + rad, v0 + rad), fill=(20, 170, 40))
    out = Path(path)
    im.save(out, format="PNG")
    return out
