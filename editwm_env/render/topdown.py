"""Bird's-eye view and the human-facing composite (``render_mode="rgb_array"``), rasterised in numpy.

The top-down view is drawn in the ego frame: the ego points to the right (forward = image right), the driver's
left is up, and the ego sits a quarter of the width from the left edge, half-way down. Road strips and lane
markings come from the same painter as the cameras (:func:`editwm_env.render.cameras.ground_classes`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from editwm_env.render.cameras import GRASS, MARKING, ROAD, VIEW_NAMES, ground_classes, lane_aabbs
from editwm_env.core.frames import ego_to_world, world_to_ego
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.scene import Boxes

__all__ = ["render_topdown", "compose", "score_colours"]

_GROUND = np.zeros((3, 3), dtype=np.uint8)  # colour by ground class
_GROUND[GRASS], _GROUND[ROAD], _GROUND[MARKING] = (118, 150, 96), (104, 104, 108), (236, 236, 230)
_VEHICLE = np.array([62, 104, 200], dtype=np.uint8)
_OBSTACLE = np.array([225, 125, 30], dtype=np.uint8)
_EGO = np.array([255, 210, 0], dtype=np.uint8)
_CHOSEN = np.array([0, 225, 255], dtype=np.uint8)
_EXPERT = np.array([235, 0, 235], dtype=np.uint8)
_UNSCORED = np.array([170, 170, 170], dtype=np.uint8)
_BACKGROUND = np.array([24, 24, 28], dtype=np.uint8)
# score colour stops: red (0) -> yellow (0.5) -> green (1)
_STOPS = np.array([[215, 40, 30], [245, 205, 40], [30, 175, 60]], dtype=np.float64)
_EGO_COLUMN = 0.25  # share of the width left of the ego


def score_colours(scores: np.ndarray) -> np.ndarray:
    """(K,) scores in [0, 1] (clipped) -> (K, 3) uint8 red -> yellow -> green; non-finite scores grey."""
    s = np.asarray(scores, dtype=np.float64)
    x = np.clip(np.nan_to_num(s, nan=0.0), 0.0, 1.0) * 2.0
    lo = np.minimum(x.astype(np.int64), 1)
    frac = (x - lo)[:, None]
    out = (_STOPS[lo] * (1.0 - frac) + _STOPS[lo + 1] * frac + 0.5).astype(np.uint8)
    out[~np.isfinite(s)] = _UNSCORED
    return out


@lru_cache(maxsize=8)
def _pixel_grid(h: int, w: int, mpp: float) -> np.ndarray:
    """(h*w, 2) ego-frame centre [m] of every top-down pixel (row-major), read-only."""
    col0, row0 = _EGO_COLUMN * w, 0.5 * h
    ex = (np.arange(w) + 0.5 - col0) * mpp
    ey = (row0 - np.arange(h) - 0.5) * mpp
    grid = np.stack(np.broadcast_arrays(ex[None, :], ey[:, None]), -1).reshape(-1, 2)
    grid.flags.writeable = False
    return grid


def _to_pixels(xy_ego: np.ndarray, h: int, w: int, mpp: float) -> tuple[np.ndarray, np.ndarray]:
    """(..., 2) ego-frame points [m] -> integer (row, col) pixel coordinates (unclipped)."""
    col = np.floor(xy_ego[..., 0] / mpp + _EGO_COLUMN * w).astype(np.int64)
    row = np.floor(0.5 * h - xy_ego[..., 1] / mpp).astype(np.int64)
    return row, col


def _fill_box(img: np.ndarray, centre: np.ndarray, heading: float, length: float, width: float,
              colour: np.ndarray, mpp: float) -> None:
    """Fill an ego-frame oriented rectangle into ``img`` (h, w, 3); its front third is drawn lighter."""
    h, w = img.shape[:2]
    reach = 0.5 * np.hypot(length, width)
    r0, c0 = _to_pixels(centre + reach, h, w, mpp)  # top-right corner of the bounding square ...
    r1, c1 = _to_pixels(centre - reach, h, w, mpp)  # ... and bottom-left
    rows, cols = slice(max(r0, 0), min(r1 + 1, h)), slice(max(c1, 0), min(c0 + 1, w))
    if rows.start >= rows.stop or cols.start >= cols.stop:
        return
    grid = _pixel_grid(h, w, mpp).reshape(h, w, 2)[rows, cols] - centre  # (h', w', 2)
    c, s = np.cos(heading), np.sin(heading)
    lx = c * grid[..., 0] + s * grid[..., 1]
    ly = -s * grid[..., 0] + c * grid[..., 1]
    inside = (np.abs(lx) <= length / 2) & (np.abs(ly) <= width / 2)
    window = img[rows, cols]
    window[inside] = colour
    window[inside & (lx > length / 6)] = (0.6 * colour + 0.4 * 255).astype(np.uint8)


def _draw_polylines(img: np.ndarray, lines: list[np.ndarray], colours: list[np.ndarray], radii: list[int],
                    mpp: float) -> None:
    """Draw ego-frame polylines, each (T, 2), in order (later ones on top), by dense sampling and disc stamps."""
    h, w = img.shape[:2]
    prio = np.full(h * w, -1, dtype=np.int64)
    pix_all, rank_all = [], []
    for rank, (line, radius) in enumerate(zip(lines, radii)):
        a, b = line[:-1], line[1:]  # (T-1, 2)
        n = int(np.clip(np.ceil(np.linalg.norm(b - a, axis=1).max(initial=0.0) / (0.5 * mpp)), 1, 2000))
        f = np.linspace(0.0, 1.0, n + 1)[:, None, None]
        pts = (a + f * (b - a)).reshape(-1, 2)  # (S, 2)
        row, col = _to_pixels(pts, h, w, mpp)
        off = np.arange(-radius, radius + 1)
        dr, dc = np.meshgrid(off, off, indexing="ij")
        disc = dr**2 + dc**2 <= radius**2 + radius
        row = (row[:, None] + dr[disc][None]).reshape(-1)
        col = (col[:, None] + dc[disc][None]).reshape(-1)
        ok = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        pix = np.unique(row[ok] * w + col[ok])
        pix_all.append(pix)
        rank_all.append(np.full(pix.size, rank))
    if not pix_all:
        return
    pix, rank = np.concatenate(pix_all), np.concatenate(rank_all)
    np.maximum.at(prio, pix, rank)
    top = prio[pix] == rank
    img.reshape(-1, 3)[pix[top]] = np.stack(colours)[rank[top]]


def _as_plan(name: str, plan: np.ndarray | None, batched: bool) -> np.ndarray | None:
    """Validate a plan array, (K, T, >=2) if ``batched`` else (T, >=2), and return its (x, y) part (float64)."""
    if plan is None:
        return None
    p = np.asarray(plan, dtype=np.float64)
    if p.ndim != 2 + batched or p.shape[-1] < 2 or p.shape[-2] < 1 or not np.isfinite(p).all():
        expected = "(K, T, 3)" if batched else "(T, 3)"
        raise ValueError(f"{name} must be finite {expected} ego-frame poses, got shape {p.shape}")
    return p[..., :2]


def render_topdown(
    roadmap: RoadMap,
    ego_pose: np.ndarray,
    boxes: Boxes,
    plans_ego: np.ndarray | None = None,
    scores: np.ndarray | None = None,
    chosen: np.ndarray | None = None,
    expert: np.ndarray | None = None,
    size: tuple[int, int] = (256, 512),
    metres_per_px: float = 0.3,
    ego_size: tuple[float, float] = (5.0, 2.0),
) -> np.ndarray:
    """Bird's-eye view around the ego, forward to the right and the driver's left up.

    Args:
        roadmap: the road to draw.
        ego_pose: (3,) ego world pose (x [m], y [m], heading [rad]).
        boxes: other road users, world frame.
        plans_ego: (K, T, 3) candidate plans in the ego frame (x forward, y left, heading) [m, rad], drawn from the
            ego centre; coloured by ``scores`` (red 0 -> green 1, best on top), grey where ``scores`` is None.
        scores: (K,) scores of the candidates, in [0, 1] (values outside are clipped; non-finite -> grey).
        chosen: (T, 3) the executed plan, ego frame, drawn thick (cyan).
        expert: (T, 3) the expert plan, ego frame (magenta).
        size: (height, width) [px].
        metres_per_px: scale [m / px].
        ego_size: (length, width) [m] of the ego rectangle.

    Returns:
        (height, width, 3) uint8 image.
    """
    h, w = int(size[0]), int(size[1])
    if h <= 0 or w <= 0 or not metres_per_px > 0.0:
        raise ValueError(f"size must be positive (height, width) pixels and metres_per_px > 0, "
                         f"got {size}, {metres_per_px}")
    pose = np.asarray(ego_pose, dtype=np.float64)
    if pose.shape != (3,) or not np.isfinite(pose).all():
        raise ValueError(f"ego_pose must be a finite (3,) world pose (x, y, heading), got shape {pose.shape}")
    mpp = float(metres_per_px)
    plans = _as_plan("plans_ego", plans_ego, batched=True)
    if scores is not None:
        scores = np.asarray(scores, dtype=np.float64)
        if plans is None or scores.shape != (plans.shape[0],):
            raise ValueError(f"scores must be (K,) matching plans_ego (K={None if plans is None else plans.shape[0]}), "
                             f"got {scores.shape}")
    chosen_xy, expert_xy = _as_plan("chosen", chosen, False), _as_plan("expert", expert, False)

    # ground
    grid = _pixel_grid(h, w, mpp)
    world, _ = ego_to_world(grid, 0.0, pose[:2], pose[2])  # (h*w, 2)
    lo, hi = world.min(axis=0), world.max(axis=0)
    a = lane_aabbs(roadmap)
    near = (a[:, 0] <= hi[0]) & (a[:, 2] >= lo[0]) & (a[:, 1] <= hi[1]) & (a[:, 3] >= lo[1])
    lanes = [lane for lane, keep in zip(roadmap.lanes, near) if keep]
    zero = np.zeros(2)
    du, _ = ego_to_world(np.array([mpp, 0.0]), 0.0, zero, pose[2])  # one column step, world frame
    dv, _ = ego_to_world(np.array([0.0, -mpp]), 0.0, zero, pose[2])  # one row step
    cls = ground_classes(lanes, world, 0.15, footprint=(du, dv), min_px=1.0, max_half_width=0.5, areas=roadmap.areas)
    img = _GROUND[cls].reshape(h, w, 3)

    # road users, then the ego
    if len(boxes):
        centre, heading = world_to_ego(boxes.xy, boxes.heading, pose[:2], pose[2])
        view_reach = mpp * np.hypot(h, w)
        for i in np.flatnonzero(np.hypot(centre[:, 0], centre[:, 1]) <= view_reach + boxes.length):
            colour = _OBSTACLE if boxes.kind[i] == 1 else _VEHICLE
            _fill_box(img, centre[i], float(heading[i]), float(boxes.length[i]), float(boxes.width[i]), colour, mpp)
    _fill_box(img, np.zeros(2), 0.0, float(ego_size[0]), float(ego_size[1]), _EGO, mpp)

    # plans: candidates (best on top), then the expert, then the chosen plan
    lines, colours, radii = [], [], []
    origin = np.zeros((1, 2))
    if plans is not None:
        cand_colours = score_colours(scores) if scores is not None else np.repeat(_UNSCORED[None], len(plans), 0)
        order = np.argsort(np.nan_to_num(scores, nan=-1.0), kind="stable") if scores is not None else range(len(plans))
        for k in order:
            lines.append(np.concatenate([origin, plans[k]]))
            colours.append(cand_colours[k])
            radii.append(0)
    for line, colour, radius in ((expert_xy, _EXPERT, 1), (chosen_xy, _CHOSEN, 2)):
        if line is not None:
            lines.append(np.concatenate([origin, line]))
            colours.append(colour)
            radii.append(radius)
    _draw_polylines(img, lines, colours, radii, mpp)
    return img


# -- composite ------------------------------------------------------------------------------------------------
# 3 x 5 bitmap glyphs, rows top to bottom
_GLYPHS = {
    "A": "010101111101101", "B": "110101110101110", "C": "011100100100011", "D": "110101101101110",
    "E": "111100110100111", "F": "111100110100100", "G": "011100101101011", "H": "101101111101101",
    "I": "111010010010111", "J": "001001001101010", "K": "101101110101101", "L": "100100100100111",
    "M": "101111111101101", "N": "110101101101101", "O": "010101101101010", "P": "110101110100100",
    "Q": "010101101110011", "R": "110101110101101", "S": "011100010001110", "T": "111010010010010",
    "U": "101101101101111", "V": "101101101101010", "W": "101101111111101", "X": "101101010101101",
    "Y": "101101010010010", "Z": "111001010100111", "0": "111101101101111", "1": "010110010010111",
    "2": "110001010100111", "3": "110001010001110", "4": "101101111001001", "5": "111100110001110",
    "6": "011100111101111", "7": "111001010010010", "8": "111101111101111", "9": "111101111001110",
    " ": "000000000000000", ".": "000000000000010", ",": "000000000010100", "-": "000000111000000",
    "+": "000010111010000", ":": "000010000010000", "=": "000111000111000", "/": "001001010100100",
    "_": "000000000000111", "(": "010100100100010", ")": "010001001001010", "%": "101001010100101",
    "?": "110001010000010",
}


def _draw_text(img: np.ndarray, text: str, row: int, col: int, scale: int = 1,
               colour: tuple[int, int, int] = (255, 255, 255)) -> None:
    """Write ``text`` (upper-cased; unknown characters as '?') into ``img`` with its top-left corner at (row, col)."""
    for i, ch in enumerate(text.upper()):
        glyph = np.array([int(b) for b in _GLYPHS.get(ch, _GLYPHS["?"])], dtype=bool).reshape(5, 3)
        glyph = np.repeat(np.repeat(glyph, scale, 0), scale, 1)
        r, c = row, col + i * 4 * scale
        win = img[max(r, 0):r + glyph.shape[0], max(c, 0):c + glyph.shape[1]]
        win[glyph[: win.shape[0], : win.shape[1]]] = colour


def compose(topdown: np.ndarray, cameras: np.ndarray, title: str | None = None) -> np.ndarray:
    """The top-down view above a row of the four camera views (front, left, right, rear, labelled).

    Cameras are enlarged by an integer factor to fill the top-down width where they can.

    Args:
        topdown: (h, w, 3) uint8.
        cameras: (4, H, W, 3) uint8 in VIEW_NAMES order.
        title: optional one-line caption drawn above (A-Z, 0-9 and a little punctuation).

    Returns:
        (rows, cols, 3) uint8 composite.
    """
    topdown, cameras = np.asarray(topdown), np.asarray(cameras)
    if topdown.ndim != 3 or topdown.shape[2] != 3 or topdown.dtype != np.uint8:
        raise ValueError(f"topdown must be (h, w, 3) uint8, got {topdown.shape} {topdown.dtype}")
    if cameras.ndim != 4 or cameras.shape[0] != len(VIEW_NAMES) or cameras.shape[3] != 3 or cameras.dtype != np.uint8:
        raise ValueError(f"cameras must be ({len(VIEW_NAMES)}, H, W, 3) uint8, got {cameras.shape} {cameras.dtype}")
    gap = 2  # [px] dark line between the top-down view and the cameras, and between cameras
    nv, ch, cw = cameras.shape[:3]
    k = max(1, topdown.shape[1] // (nv * cw))
    tiles = np.repeat(np.repeat(cameras, k, 1), k, 2)  # (4, k*H, k*W, 3)
    width = max(topdown.shape[1], nv * k * cw)
    title_h = 14 if title else 0
    out = np.empty((title_h + topdown.shape[0] + gap + k * ch, width, 3), dtype=np.uint8)
    out[:] = _BACKGROUND
    if title:
        _draw_text(out, title, 2, 4, scale=2)
    out[title_h:title_h + topdown.shape[0], :topdown.shape[1]] = topdown
    top = title_h + topdown.shape[0] + gap
    for v, name in enumerate(VIEW_NAMES):
        left = v * k * cw
        out[top:top + k * ch, left:left + k * cw] = tiles[v]
        if v:
            out[top:top + k * ch, left:left + gap // 2] = _BACKGROUND  # separator drawn over the tile's edge
        label_w = 4 * len(name) + 3
        out[top:top + 9, left:left + label_w] = _BACKGROUND
        _draw_text(out, name, top + 2, left + 2)
    return out

