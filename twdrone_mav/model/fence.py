"""The fence: where the vehicle may be (docs/design.md 4, [safety]).

Up to three limits, all active at once: the companion's polygon (safety.fence, world xy, z up),
a horizontal circle around home (PX4's GF_MAX_HOR_DIST) and a ceiling (the lower of
safety.ceiling and home + GF_MAX_VER_DIST), on the CoG. `clearance` is the signed distance
inside (negative outside) that the config check, the goal check, the breach check and the guide
use; the planner's kernels test the same limits on packed arrays (planner/packing.py pack_fence,
planner/kernels.py) and the tests check that both agree.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Fence:
    polygon: tuple = ()          # ((x, y), ...) counter- or clockwise, not closed; () = none
    circle: tuple | None = None  # (cx, cy, r): at most r from (cx, cy), horizontally
    ceiling: float = math.inf    # m, the CoG's highest z
    margin: float = 0.0          # m the plan keeps inside every limit
    sources: tuple = ()          # what each limit came from, in words (the summary's `fence`)

    @classmethod
    def from_config(cls, safety) -> "Fence":
        """The companion's own fence ([safety]); an empty one when none is configured."""
        sources = []
        if safety.fence:
            sources.append(f"safety.fence ({len(safety.fence)} vertices)")
        if safety.ceiling > 0:
            sources.append(f"safety.ceiling = {safety.ceiling:g} m")
        return cls(polygon=tuple(tuple(map(float, p)) for p in safety.fence),
                   ceiling=safety.ceiling if safety.ceiling > 0 else math.inf,
                   margin=safety.fence_margin, sources=tuple(sources))

    @property
    def active(self) -> bool:
        return bool(self.polygon) or self.circle is not None or math.isfinite(self.ceiling)

    def tightened(self, circle=None, ceiling: float = math.inf, source: str = "") -> "Fence":
        """This fence and the autopilot's limits, both in force (the ceiling: the lower)."""
        return Fence(self.polygon, circle if circle is not None else self.circle,
                     min(self.ceiling, ceiling), self.margin,
                     self.sources + ((source,) if source else ()))

    def clearance(self, points) -> np.ndarray:
        """(N,) signed distance of each point (N, 3) inside the fence: the least over its
        limits (polygon: to the nearest edge, negative outside; circle: r - distance to the
        centre; ceiling: ceiling - z); +inf without limits."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        out = self.horizontal_clearance(p)
        if math.isfinite(self.ceiling):
            out = np.minimum(out, self.ceiling - p[:, 2])
        return out

    def horizontal_clearance(self, points) -> np.ndarray:
        """clearance() without the ceiling: of the points' (N, 2+) x and y."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        out = np.full(len(p), math.inf)
        if self.polygon:
            d = np.sqrt(edge_distance2(self.polygon, p[:, 0], p[:, 1]))
            out = np.minimum(out, np.where(inside_polygon(self.polygon, p[:, 0], p[:, 1]), d, -d))
        if self.circle is not None:
            cx, cy, r = self.circle
            out = np.minimum(out, r - np.hypot(p[:, 0] - cx, p[:, 1] - cy))
        return out

    def problem(self, point, tolerance: float = 0.0) -> str | None:
        """Why the point lies outside (by more than tolerance), in words short enough for a
        STATUSTEXT, or None."""
        p = np.asarray(point, dtype=float)
        if math.isfinite(self.ceiling) and p[2] > self.ceiling + tolerance:
            return f"above the ceiling {self.ceiling:g} m"
        c = float(self.horizontal_clearance(p)[0])
        if c < -tolerance:
            return f"{-c:.2f} m outside the fence"
        return None

    def describe(self) -> dict:
        """summary.json's `fence`: the limits in force and where they came from."""
        return {"polygon": [list(v) for v in self.polygon] or None,
                "circle": list(self.circle) if self.circle is not None else None,
                "ceiling_m": self.ceiling if math.isfinite(self.ceiling) else None,
                "margin_m": self.margin, "sources": list(self.sources)}

    @classmethod
    def from_description(cls, d: dict) -> "Fence":
        """describe()'s inverse (the log's `fence`, read by replay)."""
        return cls(tuple(tuple(v) for v in d.get("polygon") or ()),
                   tuple(d["circle"]) if d.get("circle") else None,
                   d["ceiling_m"] if d.get("ceiling_m") is not None else math.inf,
                   d.get("margin_m", 0.0), tuple(d.get("sources") or ()))


def inside_polygon(polygon, x, y) -> np.ndarray:
    """Crossing number: a ray from each point towards +x crosses the boundary an odd number of
    times iff the point is inside (each edge counted half-open in y, so a vertex on the ray
    counts once)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    odd = np.zeros(np.shape(x), dtype=bool)
    n = len(polygon)
    for i in range(n):
        (ax, ay), (bx, by) = polygon[i], polygon[(i + 1) % n]
        if ay == by:
            continue
        straddles = (ay > y) != (by > y)
        odd ^= straddles & (x < ax + (y - ay) * (bx - ax) / (by - ay))
    return odd


def edge_distance2(polygon, x, y) -> np.ndarray:
    """Squared distance of each point to the nearest edge (segment) of the polygon."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    best = np.full(np.shape(x), math.inf)
    n = len(polygon)
    for i in range(n):
        (ax, ay), (bx, by) = polygon[i], polygon[(i + 1) % n]
        dx, dy = bx - ax, by - ay
        s = np.clip(((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
        best = np.minimum(best, (x - ax - s * dx) ** 2 + (y - ay - s * dy) ** 2)
    return best


def polygon_problem(polygon) -> str | None:
    """Why the vertices do not make a simple polygon (fewer than 3, a zero-length edge, edges
    that cross, no area), or None."""
    n = len(polygon)
    if n < 3:
        return f"needs at least 3 vertices (got {n})"
    pts = [tuple(map(float, p)) for p in polygon]
    for i in range(n):
        if pts[i] == pts[(i + 1) % n]:
            return f"vertices {i} and {(i + 1) % n} are the same point"
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue   # neighbours share a vertex
            if _segments_meet(pts[i], pts[(i + 1) % n], pts[j], pts[(j + 1) % n]):
                return f"edges {i} and {j} cross (the polygon must not intersect itself)"
    area = 0.5 * sum(pts[i][0] * pts[(i + 1) % n][1] - pts[(i + 1) % n][0] * pts[i][1]
                     for i in range(n))
    if abs(area) < 1e-9:
        return "has no area"
    return None


def _segments_meet(p, q, r, s) -> bool:
    def orient(a, b, c):
        v = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        return 0 if abs(v) < 1e-12 else (1 if v > 0 else -1)

    def on(a, b, c):   # c on segment ab, given collinear
        return min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= c[1] <= max(a[1], b[1])

    o1, o2, o3, o4 = orient(p, q, r), orient(p, q, s), orient(r, s, p), orient(r, s, q)
    if o1 != o2 and o3 != o4 and 0 not in (o1, o2, o3, o4):
        return True
    return ((o1 == 0 and on(p, q, r)) or (o2 == 0 and on(p, q, s)) or (o3 == 0 and on(r, s, p))
            or (o4 == 0 and on(r, s, q)))
