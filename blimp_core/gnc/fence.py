"""The geofence: where the hull may be, not only where the point Q is asked to go.

The fence is the room's walls and ceiling: a convex polygon in the plane (or the [flight] box) with a
ceiling above it, as half-spaces n . p <= d (n the outward unit normal). The floor is not a wall: it is
where the blimp lands, and the [flight] margin keeps set points off it.

The hull is the spheroid of the 6-DOF model (semi-axes a along the body's x, b across; thesis (2.17)),
centred on the body centre, its long axis along the heading (roll and pitch are small: the CG hangs
0.18 m under the CB). Its extent along a unit direction n is the support function of the spheroid,
h(n) = sqrt(b^2 + (a^2 - b^2) (n . e)^2), e = (cos psi, sin psi, 0), so how far the hull is beyond a wall
is exact: n . c + h(n) - d.

Set points are of Q, 5 cm ahead of the centre (4.5), with a heading the controllers choose: a Q set point
is inside when the hull fits there whatever the heading, i.e. Q within the walls moved in by a + q (the
worst heading points the hull's far end at the wall, Q behind the centre) and the ceiling moved down by b.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from blimp_core.gnc.planar import Q_DISTANCE, point_q


class FenceError(ValueError):
    """A fence that cannot be flown (names the [fence] key and what is wrong)."""


@dataclass(frozen=True)
class Wall:
    """A half-space n . p <= d; n the outward unit normal (nz = 0 for a wall, 1 for the ceiling)."""

    nx: float
    ny: float
    nz: float
    d: float

    def height(self, p) -> float:
        """Signed distance of the point p beyond the wall (> 0: outside)."""
        return self.nx * p[0] + self.ny * p[1] + self.nz * p[2] - self.d


@dataclass(frozen=True)
class Hull:
    """The spheroid: semi-axis a along the heading, b across and up (m)."""

    a: float
    b: float

    def extent(self, wall: Wall, psi: float) -> float:
        """h(n) = sqrt(b^2 + (a^2 - b^2) (n . e)^2): how far the hull reaches along the wall's normal."""
        along = wall.nx * math.cos(psi) + wall.ny * math.sin(psi)
        return math.sqrt(self.b ** 2 + (self.a ** 2 - self.b ** 2) * along ** 2)

    def reach(self, wall: Wall) -> float:
        """How far in from a wall Q must be for the hull to fit at any heading: a + q for a wall, b for the
        ceiling (max over psi of h(n) - q n . e)."""
        return self.b if wall.nz else self.a + Q_DISTANCE


@dataclass(frozen=True)
class Fence:
    """The walls, the hull, and the hard fence's margin beyond the soft one (m)."""

    walls: tuple[Wall, ...]
    hull: Hull
    hard_margin: float

    def beyond(self, centre, psi: float) -> float:
        """How far the hull (centre (x, y, z), heading psi) is beyond the soft fence: the largest of its
        walls' n . c + h(n) - d; negative inside (the clearance to the nearest wall)."""
        return max(w.height(centre) + self.hull.extent(w, psi) for w in self.walls)

    def beyond_at_q(self, q, psi: float) -> float:
        """beyond() for the hull whose point Q is q = (s, r, z) with heading psi ((4.5) backwards)."""
        x, y = point_q(q[0], q[1], psi, -Q_DISTANCE)
        return self.beyond((x, y, q[2]), psi)

    def clip(self, q, clearance: float = 0.0) -> tuple[float, float, float]:
        """The Q set point nearest to q = (s, r, z) at which the hull fits whatever its heading, `clearance`
        inside (q itself when it does): z under the ceiling by b, (s, r) in the walls moved in by a + q."""
        s, r, z = q
        for w in self.walls:
            if w.nz:
                z = min(z, w.d - self.hull.reach(w) - clearance)
        lines = [(w.nx, w.ny, w.d - self.hull.reach(w) - clearance) for w in self.walls if not w.nz]
        s, r = nearest_inside((s, r), lines)
        return (s, r, z)

    @property
    def ceiling(self) -> float:
        return next((w.d for w in self.walls if w.nz), float("inf"))

    def corners(self) -> list[tuple[float, float]]:
        """The polygon's corners, in order (where each wall meets the next)."""
        planar = [w for w in self.walls if not w.nz]
        out = []
        for w1, w2 in zip(planar, planar[1:] + planar[:1]):
            det = w1.nx * w2.ny - w1.ny * w2.nx
            out.append(((w1.d * w2.ny - w2.d * w1.ny) / det, (w1.nx * w2.d - w2.nx * w1.d) / det))
        return out

    def room(self) -> str:
        """The fence in words, for errors and the operator."""
        ceiling = [w.d for w in self.walls if w.nz]
        return (f"{sum(1 for w in self.walls if not w.nz)} walls{f', ceiling at {ceiling[0]:g} m' if ceiling else ''}, "
                f"hull {2 * self.hull.a:.2f} x {2 * self.hull.b:.2f} m, hard fence {self.hard_margin:g} m beyond")


def nearest_inside(p, lines) -> tuple[float, float]:
    """The point of the convex region {x : nx x + ny y <= c for each (nx, ny, c)} nearest to p (p when
    inside): the nearest among the projections of p onto each line and the lines' crossings that are
    inside (a polygon has a handful of walls: the O(n^2) candidates cost nothing)."""
    def inside(x, y) -> bool:
        return all(nx * x + ny * y <= c + 1e-9 for nx, ny, c in lines)

    if inside(*p):
        return (float(p[0]), float(p[1]))
    candidates = []
    for nx, ny, c in lines:
        over = nx * p[0] + ny * p[1] - c
        candidates.append((p[0] - over * nx, p[1] - over * ny))
    for i, (n1x, n1y, c1) in enumerate(lines):
        for n2x, n2y, c2 in lines[i + 1:]:
            det = n1x * n2y - n1y * n2x
            if abs(det) > 1e-12:
                candidates.append(((c1 * n2y - c2 * n1y) / det, (n1x * c2 - n2x * c1) / det))
    best = min((c for c in candidates if inside(*c)), key=lambda c: math.dist(c, p), default=None)
    if best is None:
        raise FenceError("the fence leaves no room for the hull")
    return (float(best[0]), float(best[1]))


def polygon_walls(points, where: str = "[fence] polygon") -> tuple[Wall, ...]:
    """The walls of a convex polygon [[x, y], ...] (either orientation): one per edge, normals outward."""
    if len(points) < 3:
        raise FenceError(f"{where}: a polygon needs at least 3 corners [x, y], got {len(points)}")
    pts = [(float(p[0]), float(p[1])) for p in points]
    area = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1])) / 2
    if abs(area) < 1e-9:
        raise FenceError(f"{where}: the corners enclose no area")
    if area < 0:
        pts.reverse()  # counter-clockwise: the outward normal of each edge is on its right
    walls = []
    for i, ((x0, y0), (x1, y1)) in enumerate(zip(pts, pts[1:] + pts[:1])):
        length = math.hypot(x1 - x0, y1 - y0)
        if length < 1e-9:
            raise FenceError(f"{where}: corner {i + 1} repeats the one before it")
        nx, ny = (y1 - y0) / length, -(x1 - x0) / length
        walls.append(Wall(nx, ny, 0.0, nx * x0 + ny * y0))
    for i, (x, y) in enumerate(pts):
        if any(w.height((x, y, 0.0)) > 1e-9 for w in walls):
            raise FenceError(f"{where}: not convex at corner [{x:g}, {y:g}] (a fence is one convex polygon: "
                             "split a room with a corner cut out into the largest convex part)")
    return tuple(walls)


def box_walls(lo, hi) -> tuple[Wall, ...]:
    """The four walls of the box [lo, hi] in x and y."""
    return polygon_walls([(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])])


def fence_from_sections(fence: dict, flight: dict, physical) -> Fence | None:
    """The deployment's fence ([fence], the room of [flight]), for the hull of `physical` (the vehicle's
    6-DOF set; [fence] hull overrides it); None when [fence] enabled = false."""
    if not fence["enabled"]:
        return None
    polygon = fence["polygon"]
    for i, corner in enumerate(polygon):
        if not (isinstance(corner, list) and len(corner) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in corner)):
            raise FenceError(f"[fence] polygon: corner {i + 1} is {corner!r}, expected [x, y] in m")
    walls = polygon_walls(polygon) if polygon else box_walls(flight["volume_min"], flight["volume_max"])
    ceiling = Wall(0.0, 0.0, 1.0, flight["volume_max"][2])
    if fence["hull"] and len(fence["hull"]) != 2:
        raise FenceError(f"[fence] hull {fence['hull']}: expected [a, b], the semi-axes in m")
    if fence["hull"]:
        a, b = fence["hull"]
    elif physical is not None:
        a, b = physical.semi_axis_long, physical.semi_axis_short
    else:
        a = b = 0.0  # a model without a hull (the prototype's, altitude only): the point itself is fenced
    if b > a:
        raise FenceError(f"[fence] hull [{a:g}, {b:g}]: the semi-axis along the heading comes first and is the longer")
    out = Fence((*walls, ceiling), Hull(a, b), fence["hard_margin"])
    try:
        out.clip(((flight["volume_min"][0] + flight["volume_max"][0]) / 2,
                  (flight["volume_min"][1] + flight["volume_max"][1]) / 2, 0.0))
    except FenceError:
        raise FenceError(f"[fence]: {out.room()}: the walls moved in by the hull's reach ({a + Q_DISTANCE:.2f} m) "
                         "leave no room to fly") from None
    return out
