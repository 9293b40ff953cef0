"""Box geometry shared by the metrics: ego corners, where the ego box sits on the map, and oriented-box overlap.

World frame throughout (see :mod:`editwm_env.core.frames`). A *state* is ``(x, y, heading, speed)``; boxes are centred
on their position, as in highway-env.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from editwm_env.core.frames import wrap_angle
from editwm_env.core.roadmap import RoadMap

__all__ = [
    "box_corners",
    "boxes_overlap",
    "overlap_triples",
    "pairwise_overlaps",
    "first_per_pair",
    "first_per_row",
    "relative_bearing",
    "lane_frames",
    "lanes_near",
    "EgoAreas",
    "ego_areas",
    "CentreOnMap",
    "centre_on_map",
]

_STRAIGHT, _SINE = 0, 1  # LaneGeometry.kind


def box_corners(xy: np.ndarray, heading: np.ndarray, length: float, width: float) -> np.ndarray:
    """Corners of centred boxes: front-left, front-right, rear-right, rear-left ("left" = the driver's left).

    Args:
        xy: (..., 2) centres [m]; heading: (...) [rad]; length, width: box size [m].

    Returns:
        (..., 4, 2) corners [m].
    """
    c, s = np.cos(heading), np.sin(heading)
    fwd = np.stack([c, s], axis=-1) * (length / 2)  # (..., 2)
    right = np.stack([-s, c], axis=-1) * (width / 2)  # world y is the driver's right
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([xy + fwd - right, xy + fwd + right, xy - fwd + right, xy - fwd - right], axis=-2)


def boxes_overlap(
    d: np.ndarray,
    heading_a: np.ndarray,
    half_length_a: np.ndarray | float,
    half_width_a: np.ndarray | float,
    heading_b: np.ndarray,
    half_length_b: np.ndarray | float,
    half_width_b: np.ndarray | float,
    sweep: np.ndarray | None = None,
) -> np.ndarray:
    """Separating-axis test of two oriented rectangles; touching counts as overlapping (like shapely's
    ``intersects``). A half length of 0 makes box A a segment across its heading (e.g. the ego's front edge).

    With ``sweep`` it is highway-env's *will intersect* test instead (``utils.are_polygons_intersecting``, which
    ``RoadObject.handle_collisions`` turns into a crash): on each of the four edge normals of A and B, A's
    projection is stretched by the projection of ``sweep`` (A's displacement minus B's over the look-ahead) and
    must meet B's. Only these four axes are tested -- not the normal of the motion -- so a box that passes a
    corner by a few centimetres while moving obliquely counts as touching, exactly as the simulator counts it.

    Args:
        d: (..., 2) centre of B minus centre of A [m]. Every other argument broadcasts against ``d[..., 0]``.
        sweep: optional (..., 2) displacement of A relative to B [m]; None (or zeros) is the plain overlap test.

    Returns:
        (...) bool.
    """
    ca, sa, cb, sb = np.cos(heading_a), np.sin(heading_a), np.cos(heading_b), np.sin(heading_b)
    cos_ab = np.abs(ca * cb + sa * sb)  # |cos(ha - hb)|
    sin_ab = np.abs(sa * cb - ca * sb)  # |sin(ha - hb)|
    dx, dy = d[..., 0], d[..., 1]
    bounds = (
        half_length_a + half_length_b * cos_ab + half_width_b * sin_ab,  # A's forward axis
        half_width_a + half_length_b * sin_ab + half_width_b * cos_ab,  # A's lateral axis
        half_length_b + half_length_a * cos_ab + half_width_a * sin_ab,  # B's forward axis
        half_width_b + half_length_a * sin_ab + half_width_a * cos_ab,  # B's lateral axis
    )
    if sweep is None:
        return (
            (np.abs(dx * ca + dy * sa) <= bounds[0])
            & (np.abs(dy * ca - dx * sa) <= bounds[1])
            & (np.abs(dx * cb + dy * sb) <= bounds[2])
            & (np.abs(dy * cb - dx * sb) <= bounds[3])
        )
    # A's interval [-b, b] (about A's centre) stretched by p on one side is [-b + min(p, 0), b + max(p, 0)]: it
    # meets B's centre offset delta iff |delta - p / 2| <= b + |p| / 2
    px, py = sweep[..., 0], sweep[..., 1]
    out = np.ones(np.broadcast(dx, px).shape, dtype=bool)
    for (ux, uy), bound in zip(((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)), bounds):
        p = px * ux + py * uy
        out &= np.abs(dx * ux + dy * uy - p / 2) <= bound + np.abs(p) / 2
    return out


def overlap_triples(
    ego_xy: np.ndarray,
    ego_heading: np.ndarray,
    ego_length: float,
    ego_width: float,
    obj_xy: np.ndarray,
    obj_heading: np.ndarray,
    obj_length: np.ndarray,
    obj_width: np.ndarray,
    active: np.ndarray | None = None,
    ego_sweep: np.ndarray | None = None,
    obj_sweep: np.ndarray | None = None,
    obj_slot: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Overlap of every ego box with every object box at the same time slot, vectorised with two culls.

    The boxes that can touch are found first per (slot, object) against the bounding box of all K ego positions
    at that slot (per plan objects: the bounding box of the object over the K futures), then per (plan, slot,
    object) by circumscribed circles; the exact test runs on the survivors. The culls only drop pairs the exact
    test would reject, so the triples do not depend on them.

    With sweeps it is highway-env's crash test instead (``RoadObject._is_colliding`` with the ego as ``self``, the
    first vehicle on the road): the circle cull becomes the simulator's own pre-check (half diagonals plus the
    ego's displacement; the object's is not added, as there) and the exact test is :func:`boxes_overlap`'s swept
    form on ``ego_sweep - obj_sweep``.

    Args:
        ego_xy: (K, N, 2) ego centres; ego_heading: (K, N); ego_length, ego_width: ego box [m].
        obj_xy: (N', M, 2) object centres, shared by the K plans, or (K, N', M, 2), one future per plan (plan k
            meets future k); obj_heading: (N', M) or (K, N', M). N' = N unless ``obj_slot`` is given.
        obj_length, obj_width: (M,) object boxes [m].
        active: optional (N, M) bool; objects outside it are never reported.
        ego_sweep: optional (K, N, 2) ego displacement over the look-ahead (velocity x 0.1 s) [m].
        obj_sweep: optional object displacement over the same look-ahead [m], laid out like ``obj_xy``; both
            sweeps or neither.
        obj_slot: optional (N,) int: slot n meets the objects at ``obj_xy[..., obj_slot[n], :, :]`` (spares the
            caller a gather of every plan's objects); None: slot n meets row n.

    Returns:
        k, n, m: (Q,) int indices of the overlapping (plan, slot, object) triples, sorted by (k, n, m).
    """
    K, N = ego_heading.shape
    M = obj_length.shape[0]
    per_plan = obj_heading.ndim == 3
    if (ego_sweep is None) != (obj_sweep is None):
        raise ValueError("overlap_triples needs both ego_sweep (K, N, 2) and obj_sweep (laid out like obj_xy), or "
                         "neither")
    if per_plan and (obj_heading.shape[0] != K or obj_heading.shape[2] != M):
        raise ValueError(f"per-plan objects need one future per plan: {K} plans, objects {obj_heading.shape} "
                         f"(expected ({K}, {N if obj_slot is None else 'T'}, {M}))")
    none = (np.zeros(0, dtype=np.intp),) * 3
    if K == 0 or N == 0 or M == 0:
        return none
    reach = np.hypot(ego_length, ego_width) / 2 + np.hypot(obj_length, obj_width) / 2 + 1e-6  # (M,)
    if ego_sweep is None:
        slot_reach = reach[None, :, None]  # (1, M, 1)
    else:
        ego_travel = np.hypot(ego_sweep[..., 0], ego_sweep[..., 1])  # (K, N) [m]
        slot_reach = (reach[None, :] + ego_travel.max(axis=0)[:, None])[..., None]  # (N, M, 1)
    lo, hi = ego_xy.min(axis=0), ego_xy.max(axis=0)  # (N, 2)
    o_lo, o_hi = (obj_xy.min(axis=0), obj_xy.max(axis=0)) if per_plan else (obj_xy, obj_xy)  # (N', M, 2)
    if obj_slot is not None:
        o_lo, o_hi = o_lo[obj_slot], o_hi[obj_slot]
    near = np.all(
        (o_hi >= lo[:, None, :] - slot_reach) & (o_lo <= hi[:, None, :] + slot_reach), axis=-1
    )  # (N, M)
    if active is not None:
        near &= active
    n_idx, m_idx = np.nonzero(near)  # (P,)
    if n_idx.size == 0:
        return none
    t_idx = n_idx if obj_slot is None else obj_slot[n_idx]  # (P,) the objects' row of each slot
    d = (obj_xy[:, t_idx, m_idx] if per_plan else obj_xy[t_idx, m_idx][None]) - ego_xy[:, n_idx]  # (K, P, 2)
    radius = reach[m_idx] if ego_sweep is None else reach[m_idx] + ego_travel[:, n_idx]  # (P,) or (K, P)
    close = d[..., 0] ** 2 + d[..., 1] ** 2 <= radius**2  # (K, P)
    kk, pp = np.nonzero(close)  # (Q,)
    if kk.size == 0:
        return none
    n_q, m_q, t_q = n_idx[pp], m_idx[pp], t_idx[pp]
    obj_at = (kk, t_q, m_q) if per_plan else (t_q, m_q)
    sweep = None if ego_sweep is None else ego_sweep[kk, n_q] - obj_sweep[obj_at]  # (Q, 2) relative displacement
    hit = boxes_overlap(
        d[kk, pp],
        ego_heading[kk, n_q],
        ego_length / 2,
        ego_width / 2,
        obj_heading[obj_at],
        obj_length[m_q] / 2,
        obj_width[m_q] / 2,
        sweep=sweep,
    )
    return kk[hit], n_q[hit], m_q[hit]


def pairwise_overlaps(
    ego_xy: np.ndarray,
    ego_heading: np.ndarray,
    ego_length: float,
    ego_width: float,
    obj_xy: np.ndarray,
    obj_heading: np.ndarray,
    obj_length: np.ndarray,
    obj_width: np.ndarray,
    active: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`overlap_triples` as a dense ``(K, N, M)`` bool array (same arguments)."""
    out = np.zeros((ego_heading.shape[0], ego_heading.shape[1], obj_length.shape[0]), dtype=bool)
    k, n, m = overlap_triples(
        ego_xy, ego_heading, ego_length, ego_width, obj_xy, obj_heading, obj_length, obj_width, active
    )
    out[k, n, m] = True
    return out


def first_per_pair(k: np.ndarray, n: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keep, for every (k, m) pair, the triple with the smallest n. (Q,) each -> (P,) each, sorted by (k, m)."""
    order = np.lexsort((n, m, k))
    k, n, m = k[order], n[order], m[order]
    first = np.ones(k.size, dtype=bool)
    first[1:] = (k[1:] != k[:-1]) | (m[1:] != m[:-1])
    return k[first], n[first], m[first]


def first_per_row(k: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every distinct k, the smallest n and its position in the input. (Q,) each -> (P,) each."""
    order = np.lexsort((n, k))
    ks, ns = k[order], n[order]
    first = np.ones(ks.size, dtype=bool)
    first[1:] = ks[1:] != ks[:-1]
    return ks[first], ns[first], order[first]


def relative_bearing(ego_xy: np.ndarray, ego_heading: np.ndarray, obj_xy: np.ndarray) -> np.ndarray:
    """|Angle| between the ego heading and the direction from the ego centre to an object centre [deg], in
    [0, 180] (nuPlan's ``is_agent_ahead`` / ``is_agent_behind`` measure). ``(..., 2), (...), (..., 2) -> (...)``."""
    d = obj_xy - ego_xy
    ang = np.arctan2(d[..., 1], d[..., 0]) - ego_heading
    return np.degrees(np.abs((ang + np.pi) % (2 * np.pi) - np.pi))


@dataclass(frozen=True)
class EgoAreas:
    """Where the ego box lies on the map at every state. All fields ``(K, T)`` bool.

    ``off_road``: some corner is outside every lane strip and paved area (NAVSIM's NON_DRIVABLE_AREA).
    ``straddling``: no single lane strip holds all four corners -- the ego spans lanes or is partly off-road
    (equal to NAVSIM's ``MULTIPLE_LANES or NON_DRIVABLE_AREA``, the only way NAVSIM uses it).
    """

    off_road: np.ndarray
    straddling: np.ndarray


def lane_frames(roadmap: RoadMap, xy: np.ndarray, lanes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Lane coordinates of points in every lane: :meth:`RoadMap.local_all` with the straight and sine lanes'
    formulas written on separate x / y arrays (several times faster on large batches; same formulas).

    Args:
        xy: (..., 2) world positions [m].
        lanes: indices into ``roadmap.lanes`` to compute (default: all), in the order given.

    Returns:
        s, r: each (L, ...) [m], L = number of lanes (or of ``lanes``).
    """
    xy = np.asarray(xy, dtype=np.float64)
    x, y = np.ascontiguousarray(xy[..., 0]), np.ascontiguousarray(xy[..., 1])
    chosen = _lanes_of(roadmap, lanes)
    s_all = np.empty((len(chosen),) + x.shape)
    r_all = np.empty_like(s_all)
    for i, lane in enumerate(chosen):
        if lane.kind in (_STRAIGHT, _SINE):
            dx, dy = x - lane.start[0], y - lane.start[1]
            s = dx * lane.direction[0] + dy * lane.direction[1]
            r = dx * lane.direction_lateral[0] + dy * lane.direction_lateral[1]
            if lane.kind == _SINE:
                r = r - lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
        else:
            s, r = lane.local_coordinates(xy)
        s_all[i], r_all[i] = s, r
    return s_all, r_all


def _lanes_of(roadmap: RoadMap, lanes: np.ndarray | None) -> list:
    """The lane geometries at indices ``lanes`` (None: every lane), in that order."""
    return roadmap.lanes if lanes is None else [roadmap.lanes[i] for i in lanes]


def _lane_column(roadmap: RoadMap, attr: str, ndim: int, lanes: np.ndarray | None = None) -> np.ndarray:
    return np.array([getattr(lane, attr) for lane in _lanes_of(roadmap, lanes)]).reshape((-1,) + (1,) * ndim)


def _inside(roadmap: RoadMap, s: np.ndarray, r: np.ndarray, lanes: np.ndarray | None = None) -> np.ndarray:
    """(L, ...) lane coordinates -> (L, ...) bool, strictly inside each strip (:meth:`RoadMap.inside_mask`)."""
    width = _lane_column(roadmap, "width", s.ndim - 1, lanes)
    length = _lane_column(roadmap, "length", s.ndim - 1, lanes)
    return (np.abs(r) <= width / 2) & (s >= 0.0) & (s <= length)


BOX_SLACK = 1e-3
"""[m] by which :func:`ego_areas` grows each lane's strip box before ruling a lane out: far above the rounding of
lane coordinates (~1e-12 m at these distances), so a lane it skips is one no point can be inside."""


CENTRELINE_REACH = 5.0
"""[m] :func:`centre_on_map` reads the lanes within this of the states' box first; only where a state is farther
than this from all their centrelines are the other lanes read too."""


def lanes_near(roadmap: RoadMap, xy: np.ndarray, grow: float = 0.0) -> np.ndarray | None:
    """Indices of the lanes whose strip box (:attr:`RoadMap.strip_bounds`, grown by ``grow`` + :data:`BOX_SLACK`)
    meets the bounding box of the points ``xy (..., 2)``. No point lies inside any other lane's strip, nor within
    ``grow`` of it laterally where the lane's longitudinal range holds the point (|r| > width / 2 + grow). None
    (every lane) where a coordinate is not finite."""
    x, y = xy[..., 0], xy[..., 1]
    lo_x, hi_x, lo_y, hi_y = x.min(initial=np.inf), x.max(initial=-np.inf), y.min(initial=np.inf), y.max(initial=-np.inf)
    if not np.isfinite([lo_x, hi_x, lo_y, hi_y]).all():
        return None
    b, m = roadmap.strip_bounds, grow + BOX_SLACK
    keep = (b[:, 0] - m <= hi_x) & (b[:, 2] + m >= lo_x) & (b[:, 1] - m <= hi_y) & (b[:, 3] + m >= lo_y)
    return np.flatnonzero(keep)


def ego_areas(corners: np.ndarray, roadmap: RoadMap) -> EgoAreas:
    """``corners (K, T, 4, 2)`` -> :class:`EgoAreas`; ``~off_road`` equals ``RoadMap.drivable`` of every corner.
    Only the lanes near the corners (:func:`lanes_near`) are evaluated: the others hold none of them."""
    corners = np.asarray(corners, dtype=np.float64)
    near = lanes_near(roadmap, corners)
    inside = _inside(roadmap, *lane_frames(roadmap, corners, near), near)  # (L near, K, T, 4)
    on_road = inside.any(axis=0)
    if len(roadmap.areas):  # paved areas (a junction's box) are drivable, but no lane: straddling is unchanged
        on_road = on_road | roadmap.in_area(corners)
    return EgoAreas(off_road=~on_road.all(axis=-1), straddling=~inside.all(axis=-1).any(axis=0))


@dataclass(frozen=True)
class CentreOnMap:
    """Map facts about the ego centre at every state; fields ``(K, T)``.

    ``oncoming``: in a lane whose direction is opposed to the ego heading, junction connectors aside
    (:meth:`RoadMap.opposite_direction_cover`).
    ``centreline_distance``: to the nearest lane centreline whose range holds the point, inf if none
    (:meth:`RoadMap.centreline_distance`) [m].
    """

    oncoming: np.ndarray
    centreline_distance: np.ndarray


def _centreline_distance(roadmap: RoadMap, s: np.ndarray, r: np.ndarray, lanes: np.ndarray | None) -> np.ndarray:
    """(L, ...) lane coordinates of ``lanes`` -> (...) |r| to the nearest of their centrelines whose range holds the
    point, inf if none."""
    if s.shape[0] == 0:
        return np.full(s.shape[1:], np.inf)
    length = _lane_column(roadmap, "length", s.ndim - 1, lanes)
    return np.where((s >= 0.0) & (s <= length), np.abs(r), np.inf).min(axis=0)


def centre_on_map(states: np.ndarray, roadmap: RoadMap) -> CentreOnMap:
    """``states (K, T, 4)`` -> :class:`CentreOnMap`. Only the lanes near the states (:func:`lanes_near` grown by
    :data:`CENTRELINE_REACH`) are read, unless a state is farther than that from all of their centrelines: the others
    hold no state and are farther from each, so the result is the same as from every lane, bit for bit."""
    xy = np.asarray(states[..., :2], dtype=np.float64)
    near = lanes_near(roadmap, xy, grow=CENTRELINE_REACH)
    s, r = lane_frames(roadmap, xy, near)  # (L near, K, T)
    inside = _inside(roadmap, s, r, near)
    lanes = _lanes_of(roadmap, near)
    heading = np.stack([lane.heading_at(s[i]) for i, lane in enumerate(lanes)]) if lanes else s  # (L near, K, T)
    opposed = np.abs(wrap_angle(heading - states[None, ..., 2])) >= np.pi / 2
    if roadmap.junction:  # junction connectors never make a point oncoming (RoadMap.opposite_direction_cover)
        opposed &= np.array([lane.index not in roadmap.junction for lane in lanes], dtype=bool).reshape(
            (-1,) + (1,) * (opposed.ndim - 1))
    dist = _centreline_distance(roadmap, s, r, near)
    if near is not None and (dist > CENTRELINE_REACH).any():  # far from every near centreline: read the others too
        far = np.setdiff1d(np.arange(len(roadmap.lanes)), near)
        if len(far):
            dist = np.minimum(dist, _centreline_distance(roadmap, *lane_frames(roadmap, xy, far), far))
    return CentreOnMap(oncoming=(inside & opposed).any(axis=0), centreline_distance=dist)
