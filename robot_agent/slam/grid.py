"""One log-odds occupancy grid: cell <-> world conversions, growth, ray updates, and the
bilinear map access the matcher needs.

``data[row, col]`` holds the log-odds of the cell whose lower-left corner is at
``origin + (col, row) * resolution`` (row 0 at the bottom, as ``nav_msgs/OccupancyGrid``).
Log-odds 0 is "unknown" (p = 0.5). Map values for matching are sampled at cell centres.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["LogOddsGrid", "MapSample", "incidence"]

F64 = NDArray[np.float64]
_SHIFT = 4  # fixed-point bits for sub-cell ray end points
_ONE = 1 << _SHIFT


class MapSample:
    """Bilinear map value M and its gradient (per cell) at a set of points."""

    __slots__ = ("dx", "dy", "value")

    def __init__(self, value: F64, dx: F64, dy: F64) -> None:
        self.value = value
        self.dx = dx
        self.dy = dy


def incidence(sx: float, sy: float, ex: F64, ey: F64, near: float = 0.2) -> F64:
    """Sine of the angle at which each beam (sensor -> end point, in angular order) meets
    the surface through its neighbours' end points, floored at 0.05; 1 where the
    neighbours are not on the same surface (a depth jump)."""
    n = ex.size
    if n < 3:
        return np.ones(n)
    du, dv = ex - sx, ey - sy
    length = np.hypot(du, dv)
    tu = np.empty_like(ex)
    tv = np.empty_like(ey)
    tu[1:-1], tv[1:-1] = ex[2:] - ex[:-2], ey[2:] - ey[:-2]
    tu[0], tv[0] = ex[1] - ex[0], ey[1] - ey[0]
    tu[-1], tv[-1] = ex[-1] - ex[-2], ey[-1] - ey[-2]
    tl = np.hypot(tu, tv)
    sin_a = np.abs(du * tv - dv * tu) / np.maximum(length * tl, 1e-12)
    same = tl < 0.1 * length + near  # neighbours on one surface
    return np.where(same, np.maximum(sin_a, 0.05), 1.0)


class LogOddsGrid:
    def __init__(
        self, resolution: float, width: int, height: int, origin: tuple[float, float]
    ) -> None:
        if not (resolution > 0 and width > 0 and height > 0):
            raise ValueError(f"bad grid geometry {resolution=} {width=} {height=}")
        self.resolution = float(resolution)
        self.origin = (float(origin[0]), float(origin[1]))
        self.data = np.zeros((height, width), dtype=np.float32)
        self._offsets = np.zeros((4, 1), dtype=np.intp)
        self._offsets_for = -1
        self._lim = np.zeros((2, 1))
        self._limits_for: tuple[int, ...] = ()

    # -- geometry ---------------------------------------------------------------------
    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        return int(self.data.shape[0])

    def world_to_map(self, x: F64 | float, y: F64 | float) -> tuple[F64, F64]:
        """World metres -> continuous cell coordinates (cell (i, j) spans [i, i+1))."""
        r = self.resolution
        return (
            (np.asarray(x, dtype=np.float64) - self.origin[0]) / r,
            (np.asarray(y, dtype=np.float64) - self.origin[1]) / r,
        )

    def world_to_cell(
        self, x: F64 | float, y: F64 | float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        u, v = self.world_to_map(x, y)
        return np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)

    def cell_to_world(
        self, col: NDArray[np.int64] | int, row: NDArray[np.int64] | int
    ) -> tuple[F64, F64]:
        """Cell indices -> world metres of the cell centre."""
        r = self.resolution
        return (
            self.origin[0] + (np.asarray(col, dtype=np.float64) + 0.5) * r,
            self.origin[1] + (np.asarray(row, dtype=np.float64) + 0.5) * r,
        )

    def contains(self, x: float, y: float) -> bool:
        u, v = self.world_to_map(x, y)
        return bool(0 <= u < self.width and 0 <= v < self.height)

    def pad(self, left: int, bottom: int, right: int, top: int) -> None:
        """Grow by whole cells on each side; existing cells keep their world position."""
        if min(left, bottom, right, top) < 0:
            raise ValueError("pad amounts must be >= 0")
        if not (left or bottom or right or top):
            return
        self.data = np.pad(self.data, ((bottom, top), (left, right)))
        r = self.resolution
        self.origin = (self.origin[0] - left * r, self.origin[1] - bottom * r)

    # -- map update -------------------------------------------------------------------
    def integrate(
        self,
        sensor: tuple[float, float],
        ex: F64,
        ey: F64,
        miss: float,
        hit: float,
        lo: float,
        hi: float,
        free_margin: float = 0.0,
        grazing: float = 0.0,
        outline_gap: float = 0.0,
        sin_incidence: F64 | None = None,
        tail: float = 0.0,
    ) -> int:
        """Trace beams from ``sensor`` to the end points (world metres): every crossed cell
        gets ``miss``, every end cell ``hit``, each cell at most once (a hit wins), then the
        touched window is clamped to [lo, hi]. Beams ending outside the grid are dropped
        (the caller grows the grid first). Returns the number of beams used.

        With ``tail`` (cells) the cells just behind each end point that this scan neither
        hit nor crossed get ``miss`` too, but only down to unknown (log-odds 0): a noisy
        range (1 % of the range on an RPLIDAR) puts some end points behind the surface,
        and without this nothing ever lowers those cells again (beams only clear in front
        of their ends), so over many scans the wall grows backwards by the noise and the
        matcher sees it further away the further it was seen from: the map and the path
        shrink about the start (0.6 % in the simulator)."""
        r = self.resolution
        w, h = self.width, self.height
        su = (sensor[0] - self.origin[0]) / r - 0.5  # pixel-centre coordinates
        sv = (sensor[1] - self.origin[1]) / r - 0.5
        eu = (ex - self.origin[0]) / r - 0.5
        ev = (ey - self.origin[1]) / r - 0.5
        keep = (eu > -0.5) & (eu < w - 0.5) & (ev > -0.5) & (ev < h - 0.5)
        if not (-0.5 < su < w - 0.5 and -0.5 < sv < h - 0.5) or not keep.any():
            return 0
        if not keep.all():
            eu, ev = eu[keep], ev[keep]
        pad = math.ceil(tail) + 1 if tail > 0.0 else 0
        c0 = max(math.floor(min(float(eu.min()), su)) - pad, 0)
        r0 = max(math.floor(min(float(ev.min()), sv)) - pad, 0)
        c1 = min(math.ceil(max(float(eu.max()), su)) + 2 + pad, w)
        r1 = min(math.ceil(max(float(ev.max()), sv)) + 2 + pad, h)
        mask = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
        n = eu.size
        segs = np.empty((n, 2, 2), dtype=np.int32)
        segs[:, 0, 0] = round((su - c0) * _ONE)
        segs[:, 0, 1] = round((sv - r0) * _ONE)
        fu, fv = eu, ev
        du, dv = eu - su, ev - sv
        length = np.hypot(du, dv)
        if free_margin > 0.0 or grazing > 0.0:  # stop the free part short of the end
            cut: F64 | float = free_margin / r
            if grazing > 0.0:
                # a beam meeting its surface at a shallow angle runs alongside it for
                # 1/tan(angle) cells before it ends: without this it would erase the wall
                if sin_incidence is None:
                    sin_a = incidence(su, sv, eu, ev, near=4.0)
                else:
                    sin_a = sin_incidence
                if not keep.all() and sin_incidence is not None:
                    sin_a = sin_a[keep]
                cut = np.maximum(cut, np.minimum(grazing / sin_a, 0.5 * length))
            k = np.maximum(length - cut, 0.0) / np.maximum(length, 1e-9)
            fu, fv = su + du * k, sv + dv * k
        segs[:, 1, 0] = np.rint((fu - c0) * _ONE)
        segs[:, 1, 1] = np.rint((fv - r0) * _ONE)
        # one C call draws every beam (OpenCV's stubs want a sequence; an N x 2 x 2 array
        # is one)
        cv2.polylines(  # type: ignore[call-overload]
            mask, segs, isClosed=False, color=1, thickness=1, lineType=cv2.LINE_8, shift=_SHIFT
        )
        hc = np.clip(np.rint(eu).astype(np.intp) - c0, 0, c1 - c0 - 1)
        hr = np.clip(np.rint(ev).astype(np.intp) - r0, 0, r1 - r0 - 1)
        mask[hr, hc] = 2
        if outline_gap > 0.0 and n >= 4:
            self._outline(mask, eu - c0, ev - r0, outline_gap / r)
        window = self.data[r0:r1, c0:c1]
        behind = None
        if tail > 0.0:
            behind = self._tails(mask.shape, eu - c0, ev - r0, du, dv, length, tail)
            behind &= mask == 0  # cells this scan hits or crosses get only that
            behind &= window > 0.0
        # each cell changes once, and a hit wins over a miss: a masked add for the many
        # free cells, indexing for the few hit ones
        cv2.add(window, miss, dst=window, mask=(mask == 1).view(np.uint8))
        hr, hc = np.nonzero(mask == 2)
        window[hr, hc] += np.float32(hit)
        if behind is not None:
            tr, tc = np.nonzero(behind)
            window[tr, tc] = np.maximum(window[tr, tc] + np.float32(miss), np.float32(0.0))
        cv2.max(window, lo, dst=window)
        cv2.min(window, hi, dst=window)
        return int(n)

    @staticmethod
    def _tails(
        shape: tuple[int, ...], u: F64, v: F64, du: F64, dv: F64, length: F64, cells: float
    ) -> NDArray[np.bool_]:
        """The cells from each end point (window pixel-centre coordinates) to ``cells``
        further along its beam."""
        k = cells / np.maximum(length, 1e-9)
        segs = np.empty((u.size, 2, 2), dtype=np.int32)
        segs[:, 0, 0] = np.rint(u * _ONE)
        segs[:, 0, 1] = np.rint(v * _ONE)
        segs[:, 1, 0] = np.rint((u + du * k) * _ONE)
        segs[:, 1, 1] = np.rint((v + dv * k) * _ONE)
        out = np.zeros(shape[:2], dtype=np.uint8)
        cv2.polylines(  # type: ignore[call-overload]
            out, segs, isClosed=False, color=1, thickness=1, lineType=cv2.LINE_8, shift=_SHIFT
        )
        return out.astype(np.bool_)

    @staticmethod
    def _outline(mask: NDArray[np.uint8], u: F64, v: F64, max_gap: float) -> None:
        """Mark as hit the surface between consecutive end points that lie on one straight
        surface (with their neighbours on each side, all four within a cell of one line)
        and less than ``max_gap`` cells apart. A wall seen at a shallow angle is hit only
        every r * dtheta / sin(angle): without this it is a dotted line, whose gaps later
        scans' free space erodes and whose dots look like structure along a corridor."""
        if u.size < 4:
            return
        gap = np.hypot(np.diff(u), np.diff(v))
        # chord from point i-1 to point i+2 for the segment (i, i+1), i = 1 .. n-3
        au, av = u[:-3], v[:-3]
        cu, cv = u[3:] - au, v[3:] - av
        chord = np.maximum(np.hypot(cu, cv), 1e-9)

        def off(k: int) -> F64:  # distance of point i+k-1 from the chord
            pu, pv = u[k : u.size - 3 + k] - au, v[k : v.size - 3 + k] - av
            return np.abs(pu * cv - pv * cu) / chord

        close = (gap[:-2] < max_gap) & (gap[1:-1] < max_gap) & (gap[2:] < max_gap)
        keep = close & (off(1) < 0.75) & (off(2) < 0.75)
        idx = np.flatnonzero(keep) + 1  # segment (i, i + 1) is surface
        if idx.size == 0:
            return
        # consecutive segments form one polyline: far fewer (costly) separate lines
        breaks = np.flatnonzero(np.diff(idx) > 1) + 1
        starts = np.concatenate(([0], breaks))
        ends = np.concatenate((breaks, [idx.size]))
        pts = np.stack((np.rint(u * _ONE), np.rint(v * _ONE)), axis=1).astype(np.int32)
        lines = [pts[idx[a] : idx[b - 1] + 2] for a, b in zip(starts, ends, strict=True)]
        cv2.polylines(
            mask, lines, isClosed=False, color=2, thickness=1, lineType=cv2.LINE_8, shift=_SHIFT
        )

    # -- map access for matching --------------------------------------------------------
    def sample(self, uv: F64, occupied_only: bool = False) -> MapSample:
        """Occupancy probability M at continuous cell coordinates ``uv`` (2 x N; cell (i, j)
        spans [i, i+1)), bilinearly interpolated between cell centres, and its exact
        gradient dM/du, dM/dv. ``uv`` is overwritten. With ``occupied_only`` free cells
        read as unknown (M >= 0.5): only occupied cells shape M, so a wall's profile is
        the same on its seen and its unseen side.

        With (x0, y0) the lower-left of the four centres around a point and (fx, fy) the
        fractions, I0..I3 = M(x0,y0), M(x0+1,y0), M(x0,y0+1), M(x0+1,y0+1):
        dM/du = (1-fy)(I1-I0) + fy(I3-I2) and dM/dv = (1-fx)(I2-I0) + fx(I3-I1) (the
        weights hector_slam's shipped code swaps). Points beyond the grid read the border
        cells, which the map keeps unknown by growing before a scan gets there."""
        w = self.width
        uv -= 0.5  # cell centres at integer coordinates
        np.maximum(uv, 0.0, out=uv)
        np.minimum(uv, self._limits(), out=uv)
        f0 = np.floor(uv)
        fx, fy = np.subtract(uv, f0, out=uv)
        idx = (f0[1] * w + f0[0]).astype(np.intp)
        # the four corners' log-odds -> probabilities in one vectorised pass (rows i0..i3)
        c = np.take(self.data.reshape(-1), idx + self._corner_offsets())
        if occupied_only:
            np.maximum(c, 0.0, out=c)
        np.negative(c, out=c)
        np.exp(c, out=c)
        c += 1.0
        i0, i1, i2, i3 = np.reciprocal(c, out=c).astype(np.float64)
        d10 = i1 - i0
        d32 = i3 - i2
        top = fx * d10
        top += i0
        bottom = fx * d32
        bottom += i2
        dy = np.subtract(bottom, top, out=bottom)  # (1-fx)(I2-I0) + fx(I3-I1)
        value = fy * dy
        value += top
        d32 -= d10
        d32 *= fy
        dx = np.add(d10, d32, out=d10)  # (1-fy)(I1-I0) + fy(I3-I2)
        return MapSample(value, dx, dy)

    def knownness(self, uv: F64) -> F64:
        """Bilinear share of seen (non-zero log-odds) cells around each point, 0..1.
        ``uv`` (2 x N, continuous cell coordinates) is not modified."""
        w = self.width
        c = np.maximum(uv - 0.5, 0.0)
        np.minimum(c, self._limits(), out=c)
        f0 = np.floor(c)
        fx, fy = c - f0
        idx = (f0[1] * w + f0[0]).astype(np.intp)
        k = (np.take(self.data.reshape(-1), idx + self._corner_offsets()) != 0).astype(np.float64)
        top = k[0] + fx * (k[1] - k[0])
        bottom = k[2] + fx * (k[3] - k[2])
        return top + fy * (bottom - top)  # type: ignore[no-any-return]

    def _limits(self) -> F64:
        if self._limits_for != self.data.shape:
            self._lim = np.array([[self.width - 1.000001], [self.height - 1.000001]])
            self._limits_for = self.data.shape
        return self._lim

    def _corner_offsets(self) -> NDArray[np.intp]:
        w = self.width
        if self._offsets_for != w:
            self._offsets = np.array([[0], [1], [w], [w + 1]], dtype=np.intp)
            self._offsets_for = w
        return self._offsets

    def occupancy(self) -> NDArray[np.int8]:
        """int8 cells: -1 unknown (never updated, log-odds 0), else the probability in
        percent (:func:`protocol.grid.classify` makes them trinary)."""
        p = np.negative(self.data)  # float32 in place: a 100 m map is 4 Mcells
        np.exp(p, out=p)
        p += np.float32(1.0)
        np.divide(np.float32(100.0), p, out=p)
        np.rint(p, out=p)
        out = p.astype(np.int8)
        out[self.data == 0] = -1
        return out
