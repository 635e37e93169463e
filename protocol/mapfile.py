"""ROS ``map_server`` maps on disk: a YAML file next to a PGM or PNG image.

Reads every mode of the YAML (``trinary``, ``scale``, ``raw``; ``negate``; thresholds) and
writes ``trinary`` maps as ``map_saver`` does (free 254, occupied 0, unknown 205), plus an
optional PNG. The YAML subset map_server writes (``key: value``, flow lists, comments) is
parsed here, so no YAML library is needed. PGM is read and written with numpy; PNG needs
OpenCV, imported only when a PNG is touched (the one exception to protocol's pure imports).
"""

from __future__ import annotations

import ast
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from protocol.errors import DecodeError
from protocol.grid import FREE_MAX, OCCUPIED_MIN, OccupancyGrid
from protocol.persist import atomic_write_bytes

__all__ = ["MapMeta", "grid_to_image", "read_map", "read_map_yaml", "write_map", "write_png"]

MODES = ("trinary", "scale", "raw")


@dataclass(frozen=True)
class MapMeta:
    image: Path
    resolution: float
    origin: tuple[float, float, float]
    negate: bool = False
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    mode: str = "trinary"


def _parse_scalar(text: str, path: Path, lineno: int) -> object:
    text = text.strip()
    if text.startswith("["):
        if not text.endswith("]"):
            raise DecodeError(f"{path}:{lineno}: unterminated list {text!r}")
        return [_parse_scalar(p, path, lineno) for p in text[1:-1].split(",") if p.strip()]
    if text[:1] in "'\"":
        try:
            return ast.literal_eval(text)
        except (ValueError, SyntaxError) as e:
            raise DecodeError(f"{path}:{lineno}: bad quoted string {text!r}") from e
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def _parse_yaml(path: Path) -> dict[str, tuple[object, int]]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise DecodeError(f"{path}: cannot read map YAML: {e}") from e
    out: dict[str, tuple[object, int]] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        body = line.split(" #", 1)[0] if not line.lstrip().startswith("#") else ""
        if not body.strip():
            continue
        if ":" not in body:
            raise DecodeError(f"{path}:{lineno}: expected 'key: value', got {line.strip()!r}")
        key, value = body.split(":", 1)
        out[key.strip()] = (_parse_scalar(value, path, lineno), lineno)
    return out


def read_map_yaml(path: str | os.PathLike[str]) -> MapMeta:
    """Parse and validate a map_server YAML; errors name the file, line and key."""
    p = Path(path)
    y = _parse_yaml(p)

    def need(key: str) -> tuple[object, int]:
        if key not in y:
            raise DecodeError(f"{p}: missing key '{key}'")
        return y[key]

    def number(
        key: str, default: float | None = None, lo: float = -math.inf, hi: float = math.inf
    ) -> float:
        if key not in y and default is not None:
            return default
        v, line = need(key)
        if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= float(v) <= hi:
            raise DecodeError(f"{p}:{line}: '{key}' must be a number in [{lo}, {hi}], got {v!r}")
        return float(v)

    image, line = need("image")
    if not isinstance(image, str) or not image:
        raise DecodeError(f"{p}:{line}: 'image' must be a file name")
    origin, line = need("origin")
    if (
        not isinstance(origin, list)
        or len(origin) != 3
        or not all(isinstance(o, int | float) and math.isfinite(o) for o in origin)
    ):
        raise DecodeError(f"{p}:{line}: 'origin' must be [x, y, yaw], got {origin!r}")
    mode = y.get("mode", ("trinary", 0))
    if mode[0] not in MODES:
        raise DecodeError(f"{p}:{mode[1]}: 'mode' must be one of {MODES}, got {mode[0]!r}")
    negate = number("negate", 0.0, 0, 1)
    img = Path(image)
    meta = MapMeta(
        image=img if img.is_absolute() else p.parent / img,
        resolution=number("resolution", lo=1e-6, hi=100.0),
        origin=(float(origin[0]), float(origin[1]), float(origin[2])),
        negate=bool(negate),
        occupied_thresh=number("occupied_thresh", 0.65, 0, 1),
        free_thresh=number("free_thresh", 0.196, 0, 1),
        mode=str(mode[0]),
    )
    if meta.free_thresh >= meta.occupied_thresh and meta.mode != "raw":
        raise DecodeError(
            f"{p}: free_thresh {meta.free_thresh} must be < occupied_thresh {meta.occupied_thresh}"
        )
    return meta


def _read_pgm(path: Path) -> NDArray[np.uint8]:
    data = path.read_bytes()
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < 4:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            pos = data.find(b"\n", pos) + 1 or len(data)
            continue
        start = pos
        while pos < len(data) and not data[pos : pos + 1].isspace():
            pos += 1
        if start == pos:
            raise DecodeError(f"{path}: truncated PGM header")
        tokens.append(data[start:pos])
    magic = tokens[0]
    try:
        w, h, maxval = (int(t) for t in tokens[1:4])
    except ValueError as e:
        raise DecodeError(f"{path}: bad PGM header {tokens!r}") from e
    if magic not in (b"P5", b"P2") or not 0 < maxval < 65536 or w <= 0 or h <= 0:
        raise DecodeError(f"{path}: not a PGM image (header {tokens!r})")
    if w * h > 400_000_000:
        raise DecodeError(f"{path}: PGM of {w}x{h} is too large")
    if magic == b"P2":
        vals = np.array(data[pos:].split()[: w * h], dtype=np.int64)
        if vals.size != w * h:
            raise DecodeError(f"{path}: ASCII PGM has {vals.size} values, expected {w * h}")
        img = vals.reshape(h, w)
    else:
        pos += 1  # exactly one whitespace byte after maxval
        bpp = 2 if maxval > 255 else 1
        need = w * h * bpp
        if len(data) - pos < need:
            raise DecodeError(
                f"{path}: PGM pixel data truncated at byte {len(data)} "
                f"(need {need} bytes from byte {pos})"
            )
        dtype = ">u2" if bpp == 2 else np.uint8
        img = np.frombuffer(data, dtype=dtype, count=w * h, offset=pos).reshape(h, w)
    scaled = np.round(img.astype(np.float64) * (255.0 / maxval))
    return scaled.astype(np.uint8)


def _read_image(path: Path) -> NDArray[np.uint8]:
    if not path.is_file():
        raise DecodeError(f"{path}: map image not found")
    if path.suffix.lower() in (".pgm", ".pnm"):
        return _read_pgm(path)
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DecodeError(f"{path}: OpenCV cannot read this image")
    if img.ndim == 3:
        alpha = img.shape[2] == 4
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if alpha else cv2.COLOR_BGR2GRAY)
    if img.dtype == np.uint16:
        img = (img.astype(np.float64) / 257.0).round().astype(np.uint8)
    elif img.dtype != np.uint8:
        raise DecodeError(f"{path}: unsupported pixel type {img.dtype} (want 8 or 16 bit)")
    return np.asarray(img, dtype=np.uint8)


def read_map(path: str | os.PathLike[str]) -> OccupancyGrid:
    """Load a map_server map (YAML path) as an :class:`OccupancyGrid` (row 0 at the bottom)."""
    meta = read_map_yaml(path)
    img = _read_image(meta.image)
    if meta.mode == "raw":
        cells = img.astype(np.int16)
        cells[cells > 100] = -1
    else:
        p = img.astype(np.float64) / 255.0
        occ = p if meta.negate else 1.0 - p
        cells = np.full(img.shape, -1, dtype=np.int16)
        cells[occ > meta.occupied_thresh] = 100
        cells[occ < meta.free_thresh] = 0
        if meta.mode == "scale":
            mid = (occ >= meta.free_thresh) & (occ <= meta.occupied_thresh)
            span = meta.occupied_thresh - meta.free_thresh
            cells[mid] = np.round(99 * (occ[mid] - meta.free_thresh) / span).astype(np.int16)
    data = np.ascontiguousarray(np.flipud(cells).astype(np.int8))
    return OccupancyGrid(data, meta.resolution, *meta.origin)


def grid_to_image(
    grid: OccupancyGrid, *, occupied: int = OCCUPIED_MIN, free: int = FREE_MAX
) -> NDArray[np.uint8]:
    """Trinary grey image as map_saver writes it (top row = highest y): free 254,
    occupied 0, unknown 205. ``occupied``/``free`` are the percent thresholds."""
    d = grid.data
    img = np.full(d.shape, 205, dtype=np.uint8)
    img[(d >= 0) & (d <= free)] = 254
    img[d >= occupied] = 0
    return np.ascontiguousarray(np.flipud(img))


def write_png(path: str | os.PathLike[str], image: NDArray[np.uint8]) -> None:
    """Write a grey or BGR image as PNG, atomically."""
    import cv2

    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    atomic_write_bytes(Path(path), buf.tobytes())


def write_map(
    yaml_path: str | os.PathLike[str], grid: OccupancyGrid, *, png: bool = True
) -> list[Path]:
    """Write ``X.yaml`` + ``X.pgm`` (trinary, map_saver thresholds) and optionally ``X.png``.

    Returns the paths written. Each file is written atomically (temp file + rename).
    """
    yp = Path(yaml_path)
    pgm = yp.with_suffix(".pgm")
    img = grid_to_image(grid)
    header = (
        f"P5\n# CREATOR: fleetmap {grid.resolution:.3f} m/pix\n{grid.width} {grid.height}\n255\n"
    )
    atomic_write_bytes(pgm, header.encode() + img.tobytes())
    yaml = (
        f"image: {pgm.name}\nmode: trinary\nresolution: {grid.resolution:.6f}\n"
        f"origin: [{grid.origin_x:.6f}, {grid.origin_y:.6f}, {grid.origin_yaw:.6f}]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    atomic_write_bytes(yp, yaml.encode())
    written = [yp, pgm]
    if png:
        write_png(yp.with_suffix(".png"), img)
        written.append(yp.with_suffix(".png"))
    return written
