"""Four ego-mounted pinhole cameras rendered by a vectorised numpy ray caster.

The scene is flat ground (``z = 0``) painted from a :class:`~editwm_env.core.roadmap.RoadMap` (grass, asphalt on the
lane strips and the paved areas beside them, lane markings by line type) plus the road users of a
:class:`~editwm_env.core.scene.Boxes` snapshot as shaded 3-D boxes resting on the ground, under a sky gradient that
fades into fog at ``max_distance``.

Everything that does not depend on the ego pose is computed once in :class:`CameraRig`: the ray of every pixel,
where rays pointing down meet the ground (the camera height is fixed, so the ground hit points are fixed *in the
ego frame*), the sky and fog colours. A render then only moves the ground points to the world frame, paints them,
and intersects the few (box, pixel) pairs whose projected bounding rectangles overlap.

Frames: rays live in the ego frame (x forward, y left, z up, see :mod:`editwm_env.core.frames`); the views look along
ego yaw 0 (front), +90 deg (left = the driver's left), -90 deg (right) and 180 deg (rear). Image rows go down,
columns go to the camera's right.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import LineType

from editwm_env.core.frames import ego_to_world, world_to_ego
from editwm_env.core.roadmap import LaneGeometry, RoadMap, in_rectangles
from editwm_env.core.scene import Boxes
from editwm_env.fields import ConfigError, check_fields, checked

__all__ = ["VIEW_NAMES", "VIEW_YAWS_DEG", "CameraConfig", "CameraRig", "ground_classes", "lane_aabbs", "view_fov_deg"]

VIEW_NAMES: tuple[str, ...] = ("front", "left", "right", "rear")
VIEW_YAWS_DEG: tuple[float, ...] = (0.0, 90.0, -90.0, 180.0)  # ego-frame yaw of each view (CCW, left positive)

GRASS, ROAD, MARKING = 0, 1, 2  # ground classes returned by ground_classes

_NEAR = 0.05  # [m] near plane used to clip box corners behind a camera
# the 12 edges of a box whose 8 corners are ordered (x sign, y sign, z level) as in CameraRig._box_corners
_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
)
_CORNER_SIGNS = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)  # (4, 2) footprint corners

Colour = tuple[int, int, int]


@dataclass(frozen=True)
class CameraConfig:
    """Camera rig and scene appearance. Lengths in metres, angles in degrees, colours RGB ints in [0, 255].
    Each field's range is declared with it (:func:`editwm_env.fields.checked`)."""

    height: int = checked(64, ge=1, le=512)  # [px] image rows (with width: 4 views x 4 frames fit in memory)
    width: int = checked(128, ge=1, le=1024)  # [px] image columns
    fov_deg: float = checked(90.0, gt=0.0, lt=180.0)  # [deg] horizontal field of view of each view
    # [deg] the front view's own horizontal field of view (a narrow forward camera, as on real rigs: more pixels on
    # the vehicles ahead); 0: fov_deg like the other views
    front_fov_deg: float = checked(0.0, ge=0.0, lt=180.0)
    mount_height: float = checked(1.5, gt=0.0, le=10.0)  # [m] camera height above the ground
    pitch_deg: float = checked(5.0, gt=-90.0, lt=90.0)  # [deg] downward pitch of every view
    # [m] (x forward, y left) ego-frame mount position of each view, in VIEW_NAMES order
    mount_offsets: tuple[tuple[float, float], ...] = checked(((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)),
                                                             ge=-10.0, le=10.0, length=len(VIEW_NAMES))
    max_distance: float = checked(150.0, gt=0.0, le=1000.0)  # [m] nothing is drawn beyond this ray length (fog / sky)
    # [m] ray length where fog starts, at most max_distance; colours reach the horizon colour at max_distance
    fog_start: float = checked(60.0, ge=0.0, le=1000.0)
    vehicle_height: float = checked(1.5, gt=0.0, le=10.0)  # [m] box height of Boxes.kind == 0
    obstacle_height: float = checked(1.0, gt=0.0, le=10.0)  # [m] box height of Boxes.kind == 1
    marking_width: float = checked(0.15, gt=0.0, le=5.0)  # [m] painted lane-line width
    # [px] far markings are widened to at least this many pixels so they do not vanish
    marking_min_px: float = checked(1.0, ge=0.0, le=100.0)
    # [m] cap of a widened marking (near the horizon one pixel covers metres)
    marking_max_width: float = checked(1.0, gt=0.0, le=10.0)
    dash_on: float = checked(3.0, gt=0.0, le=100.0)  # [m] painted length of a STRIPED line's dash
    dash_off: float = checked(6.0, ge=0.0, le=100.0)  # [m] gap between dashes
    # ego frame (x fwd, y left, z up), towards the light; any non-zero length
    light_dir: tuple[float, float, float] = checked((-0.45, 0.55, 0.7), ge=-1e3, le=1e3)
    ambient: float = checked(0.5, ge=0.0, le=1.0)  # share of a box colour lit by ambient light
    texture: float = checked(0.04, ge=0.0, lt=1.0)  # relative brightness jitter of ground cells (motion cue)
    texture_cell: float = checked(1.0, gt=0.0, le=100.0)  # [m] side of a ground texture cell
    sky_zenith: Colour = checked((92, 140, 205), ge=0, le=255)
    sky_horizon: Colour = checked((196, 212, 226), ge=0, le=255)  # also the fog colour
    grass: Colour = checked((82, 128, 60), ge=0, le=255)
    asphalt: Colour = checked((78, 78, 82), ge=0, le=255)
    marking: Colour = checked((232, 232, 226), ge=0, le=255)
    vehicle: Colour = checked((48, 108, 220), ge=0, le=255)
    obstacle: Colour = checked((215, 120, 30), ge=0, le=255)

    def __post_init__(self) -> None:
        check_fields(self, "camera")
        if self.fog_start > self.max_distance:
            raise ConfigError(f"camera.fog_start must be in [0, max_distance={self.max_distance}], "
                              f"got {self.fog_start}", field="camera.fog_start")
        if np.linalg.norm(np.asarray(self.light_dir, dtype=float)) < 1e-6:
            raise ConfigError(f"camera.light_dir must be a non-zero 3-vector, got {self.light_dir!r}",
                              field="camera.light_dir")


def view_fov_deg(config: CameraConfig) -> tuple[float, ...]:
    """The horizontal field of view [deg] of each view, in VIEW_NAMES order."""
    return (config.front_fov_deg or config.fov_deg,) + (config.fov_deg,) * (len(VIEW_NAMES) - 1)


BOUNDED_LANES = 4
"""With more lanes than this near the ego, each lane is painted only at the ground points within its box (sorting
the points costs more than it saves on a few long lanes). One render of the default rig, with and without the
boxes, side by side on 2 AMD EPYC cores: Roundabout 50 -> 9 ms, Intersection 19 -> 6 ms, Merge 5.6 -> 4.8 ms; the
3-lane Highway 4.0 ms without (4.5 with). ``benchmarks/speed.py`` reports the cameras' share of a step per scenario;
``tests/test_cameras.py`` checks that the boxes change no pixel."""


def lane_aabbs(roadmap: RoadMap, margin: float = 1.0) -> np.ndarray:
    """(n_lanes, 4) world axis-aligned bounds (xmin, ymin, xmax, ymax) [m] of every lane strip
    (:attr:`RoadMap.strip_bounds`), grown by ``margin``."""
    return roadmap.strip_bounds + np.array([-margin, -margin, margin, margin])


def ground_classes(
    lanes: list[LaneGeometry],
    xy: np.ndarray,
    marking_width: float = 0.15,
    dash_on: float = 3.0,
    dash_off: float = 6.0,
    footprint: tuple[np.ndarray, np.ndarray] | None = None,
    min_px: float = 1.0,
    max_half_width: float = 0.5,
    areas: np.ndarray | None = None,
    bounds: np.ndarray | None = None,
) -> np.ndarray:
    """Paint world ground points: GRASS (0), ROAD (1, inside a lane strip or a paved area) or MARKING (2, on a lane
    line).

    A lane's ``line_types[0]`` lies at ``r = -width/2`` and ``line_types[1]`` at ``r = +width/2``; STRIPED lines are
    dashed along the lane's ``s`` (``dash_on`` painted, ``dash_off`` gap), CONTINUOUS and CONTINUOUS_LINE are solid,
    NONE is not painted. Longitudinal bounds are strict: ``0 <= s <= length``.

    Points are pixel centres. With ``footprint`` a line is also painted where it crosses at least ``min_px`` of a
    pixel's ground footprint (conservative rasterisation), so far lines stay continuous instead of breaking up.

    Args:
        lanes: the lanes to paint (e.g. ``RoadMap.lanes``, or the ones near the points).
        xy: (..., 2) world positions [m].
        marking_width: painted line width [m].
        footprint: optional ``(du, dv)``, each (..., 2): world ground displacement [m] of one pixel step along the
            image columns and rows at each point.
        min_px: with ``footprint``, lines are at least this many pixels wide.
        max_half_width: cap [m] of a widened line's half width (near the horizon a pixel covers metres).
        areas: optional (n, 4) paved areas beside the lanes, ``(x_min, y_min, x_max, y_max)`` [m] (``RoadMap.areas``:
            a junction's box), painted as road; DAC counts them drivable too.
        bounds: optional (len(lanes), 4) world boxes ``(x_min, y_min, x_max, y_max)`` [m] that hold each lane's
            strip (:func:`lane_aabbs`): a lane is then evaluated only at the points within its box grown by
            ``max(marking_width / 2, max_half_width)`` (the widest line it can paint), the same classes in less
            time where lanes cover a small part of the view (junctions).

    Returns:
        (...) uint8 ground class.
    """
    xy = np.asarray(xy, dtype=np.float64)
    shape = xy.shape[:-1]
    flat = xy.reshape(-1, 2)
    n = len(flat)
    road = np.zeros(n, dtype=bool)
    mark = np.zeros(n, dtype=bool)
    if footprint is not None:
        footprint = tuple(np.asarray(f, dtype=np.float64).reshape(-1, 2) for f in footprint)
    if bounds is not None:
        bounds = np.asarray(bounds, dtype=np.float64)
        if bounds.shape != (len(lanes), 4):
            raise ValueError(f"bounds must be (len(lanes), 4) = ({len(lanes)}, 4), got {bounds.shape}")
        order = np.argsort(flat[:, 0], kind="stable")  # the points by x: each lane's x-range is one slice
        xs = flat[order, 0]
        grow = max(marking_width / 2, max_half_width)
    period = dash_on + dash_off
    widened: dict[float, tuple[np.ndarray, np.ndarray]] = {}  # straight-lane heading -> (half width, dash slack)
    for i, lane in enumerate(lanes):
        if bounds is None:
            idx, pts = slice(None), flat
        else:
            x0, y0, x1, y1 = bounds[i]
            rows = order[np.searchsorted(xs, x0 - grow, "left"):np.searchsorted(xs, x1 + grow, "right")]
            y = flat[rows, 1]
            idx = rows[(y >= y0 - grow) & (y <= y1 + grow)]
            if idx.size == 0:
                continue
            pts = flat[idx]
        s, r = lane.local_coordinates(pts)
        along = (s >= 0.0) & (s <= lane.length)
        hw = lane.width / 2
        road[idx] |= along & (np.abs(r) <= hw)
        if all(line == LineType.NONE for line in lane.line_types):
            continue
        half, slack = marking_width / 2, 0.0
        if footprint is not None:
            key = lane.heading if lane.kind == 0 else None
            if key in widened:  # per point of the whole set: this lane's points are picked below
                half, slack = widened[key]
            else:
                if key is not None:  # straight lanes: one heading, the widths of every point once
                    h, du, dv = lane.heading, footprint[0], footprint[1]
                else:
                    h, du, dv = lane.heading_at(s), footprint[0][idx], footprint[1][idx]
                ch, sh = np.cos(h), np.sin(h)  # world longitudinal direction; lateral is (-sh, ch)
                across = np.abs(du[..., 1] * ch - du[..., 0] * sh) + np.abs(dv[..., 1] * ch - dv[..., 0] * sh)
                along_px = np.abs(du[..., 0] * ch + du[..., 1] * sh) + np.abs(dv[..., 0] * ch + dv[..., 1] * sh)
                half = np.clip((0.5 * min_px) * across, half, max(half, max_half_width))
                slack = (0.5 * min_px) * along_px  # a dash is painted where it overlaps the pixel's footprint
                if key is not None:
                    widened[key] = (half, slack)
            if key is not None and bounds is not None:
                half, slack = half[idx], slack[idx]
        paint_any = np.zeros(len(pts), dtype=bool)
        for side, line in zip((-1.0, 1.0), lane.line_types):
            if line == LineType.NONE:
                continue
            paint = along & (np.abs(r - side * hw) <= half)
            if line == LineType.STRIPED and period > 0.0:
                phase = s + slack
                phase -= np.floor(phase * (1.0 / period)) * period  # = mod(phase, period), much faster than np.mod
                paint &= phase < dash_on + 2.0 * slack
            paint_any |= paint
        mark[idx] |= paint_any
    if areas is not None and len(areas):
        road |= in_rectangles(flat, areas)
    out = np.maximum(road.view(np.uint8), mark.view(np.uint8) * np.uint8(MARKING))
    return out.reshape(shape)


class CameraRig:
    """Renders the four views of an ego-mounted rig. Reads its inputs only.

    Args:
        config: the rig and scene appearance.
        roadmap: the road network the ground is painted from.
    """

    def __init__(self, config: CameraConfig, roadmap: RoadMap):
        self.config = config
        self.roadmap = roadmap
        cfg = config
        h, w, nv = cfg.height, cfg.width, len(VIEW_NAMES)
        self.focal = (w / 2) / np.tan(np.radians(np.array(view_fov_deg(cfg))) / 2)  # (V,) [px]
        pitch = np.radians(cfg.pitch_deg)
        yaws = np.radians(np.array(VIEW_YAWS_DEG))
        cy, sy, cp, sp = np.cos(yaws), np.sin(yaws), np.cos(pitch), np.sin(pitch)
        fwd = np.stack([cy * cp, sy * cp, np.full(nv, -sp)], -1)  # (V, 3)
        right = np.stack([sy, -cy, np.zeros(nv)], -1)  # (V, 3)
        down = -np.stack([cy * sp, sy * sp, np.full(nv, cp)], -1)  # (V, 3)
        self._basis = np.stack([right, down, fwd], axis=1)  # (V, 3, 3) rows: camera x (right), y (down), z (fwd)
        off = np.asarray(cfg.mount_offsets, dtype=np.float64)
        self._origins = np.concatenate([off, np.full((nv, 1), cfg.mount_height)], axis=1)  # (V, 3) ego frame

        u = (np.arange(w) + 0.5 - w / 2)[None] / self.focal[:, None]  # (V, W) right
        v = (np.arange(h) + 0.5 - h / 2)[None] / self.focal[:, None]  # (V, H) down
        d = (fwd[:, None, None] + u[:, None, :, None] * right[:, None, None]
             + v[:, :, None, None] * down[:, None, None])  # (V, H, W, 3)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        dirs = d.reshape(-1, 3).astype(np.float32)  # (N, 3), N = V*H*W
        self._dx, self._dy, self._dz = (np.ascontiguousarray(dirs[:, k]) for k in range(3))  # (N,) each
        with np.errstate(divide="ignore"):
            self._inv_dz = (1.0 / self._dz).astype(np.float32)
        self._view_of = np.repeat(np.arange(nv), h * w)  # (N,)
        dz = d[..., 2].reshape(-1)

        # ground: rays pointing down meet z = 0 at a fixed ego-frame point. Every view has the same pitch, so the
        # ray's z only depends on the view's row: the ground is the block of rows from the first one that reaches
        # the ground within max_distance in any view down to the bottom, in every view (pixels in it beyond
        # max_distance: fog; with a narrower front view, its rows in the block that miss the ground: its sky).
        with np.errstate(divide="ignore"):
            t = np.where(dz < -1e-9, cfg.mount_height / np.maximum(-dz, 1e-12), np.inf)  # (N,) [m]
        # (N,) farthest ray length at which a box may be seen: the ground hit or max_distance
        self._t_limit = np.minimum(t, cfg.max_distance).astype(np.float32)
        rows = np.flatnonzero((t.reshape(nv, h, w) <= cfg.max_distance).any(axis=(0, 2)))
        self._g0 = int(rows[0]) * w if rows.size else h * w  # first ground pixel of each view (flat)
        ground = (np.arange(h * w) >= self._g0)[None].repeat(nv, 0).reshape(-1)  # (N,) in the ground block
        sky = ~np.isfinite(t[ground])  # (Ng,) block pixels whose ray misses the ground (only with front_fov_deg)
        tg = np.where(sky, 0.0, t[ground])
        o = self._origins[self._view_of[ground]]
        self._ground_ego = o[:, :2] + tg[:, None] * d.reshape(-1, 3)[ground, :2]  # (Ng, 2) ego frame [m]
        # ground displacement per pixel column / row: derivative of o + h q / (-q_z), q the unnormalised ray
        q = (fwd[:, None, None] + u[:, None, :, None] * right[:, None, None]
             + v[:, :, None, None] * down[:, None, None]).reshape(-1, 3)[ground]  # (Ng, 3)
        vw = self._view_of[ground]
        qz = np.where(sky[:, None], -1.0, q[:, 2:3])  # (Ng, 1) a sky pixel gets a zero footprint below
        inv = np.where(sky[:, None], 0.0, cfg.mount_height / (-qz) / self.focal[vw][:, None])  # (Ng, 1)
        self._ground_du = inv * right[vw, :2]  # (Ng, 2) ego frame [m / px]
        self._ground_dv = inv * (down[vw, :2] + q[:, :2] * down[vw, 2:3] / (-qz))  # (Ng, 2) [m / px]
        horizon, zenith = np.array(cfg.sky_horizon, np.float32), np.array(cfg.sky_zenith, np.float32)
        k = np.clip(dz / 0.35, 0.0, 1.0).astype(np.float32)[:, None]
        self._horizon = horizon
        self._base = (horizon + k * (zenith - horizon)).reshape(nv, h * w, 3)  # sky gradient, fog below the horizon
        fog = self._fog(tg)  # (Ng,)
        # (Ng,) share of the ground colour left by the fog, and (Ng, 3) the fog's contribution; a sky pixel of the
        # block keeps none of the ground and all of its sky colour
        self._ground_clear = np.where(sky, np.float32(0.0), 1.0 - fog)
        self._ground_fogged = np.where(sky[:, None], self._base.reshape(-1, 3)[ground],
                                       fog[:, None] * np.array(cfg.sky_horizon, np.float32))
        self._palette = np.array([cfg.grass, cfg.asphalt, cfg.marking], dtype=np.float32)  # by ground class
        self._box_colour = np.array([cfg.vehicle, cfg.obstacle], dtype=np.float32)  # by Boxes.kind
        self._box_height = np.array([cfg.vehicle_height, cfg.obstacle_height])
        self._light = np.asarray(cfg.light_dir, dtype=np.float64) / np.linalg.norm(cfg.light_dir)
        self._lane_aabbs = lane_aabbs(roadmap, margin=1.0)
        self._reach = cfg.max_distance + float(np.abs(off).max())  # [m] farthest point a ray can reach from the ego

    # -- public --------------------------------------------------------------------------------------------
    def render(self, ego_pose: np.ndarray, boxes: Boxes, depth: bool = False):
        """Render all views.

        Args:
            ego_pose: (3,) ego world pose (x [m], y [m], heading [rad]) in highway-env's frame.
            boxes: road users other than the ego (world frame).
            depth: also return the road users' depth image.

        Returns:
            (4, H, W, 3) uint8 images in VIEW_NAMES order (front, left, right, rear); with ``depth``, also
            (4, H, W) float32: per pixel the distance along its ray to the nearest road user it shows [m], inf where
            it shows none (sky, road, beyond max_distance). The images are the same either way.
        """
        pose = np.asarray(ego_pose, dtype=np.float64)
        if pose.shape != (3,) or not np.isfinite(pose).all():
            raise ValueError(f"ego_pose must be a finite (3,) world pose (x, y, heading) [m, m, rad], "
                             f"got shape {pose.shape}: {pose}")
        if not isinstance(boxes, Boxes):
            raise TypeError(f"boxes must be an editwm_env.core.scene.Boxes, got {type(boxes).__name__}")
        cfg = self.config
        nv = len(VIEW_NAMES)
        img = np.empty((nv, cfg.height * cfg.width, 3), dtype=np.float32)
        img[:, : self._g0] = self._base[:, : self._g0]
        img[:, self._g0 :] = self._paint_ground(pose).reshape(nv, -1, 3)
        img = img.reshape(-1, 3)
        hits = self._paint_boxes(img, pose, boxes)
        out = (img + 0.5).astype(np.uint8).reshape(nv, cfg.height, cfg.width, 3)
        if not depth:
            return out
        z = np.full(nv * cfg.height * cfg.width, np.inf, dtype=np.float32)
        if hits is not None:
            z[hits[0]] = hits[1]
        return out, z.reshape(nv, cfg.height, cfg.width)

    # -- ground --------------------------------------------------------------------------------------------
    def _fog(self, t: np.ndarray) -> np.ndarray:
        cfg = self.config
        span = max(cfg.max_distance - cfg.fog_start, 1e-6)
        return np.clip((t - cfg.fog_start) / span, 0.0, 1.0).astype(np.float32)

    def _paint_ground(self, pose: np.ndarray) -> np.ndarray:
        """(Ng, 3) float32 colours of the ground block (V, rows >= first ground row) for the ego at ``pose``."""
        cfg = self.config
        xy, _ = ego_to_world(self._ground_ego, 0.0, pose[:2], pose[2])  # (Ng, 2) world
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        a = self._lane_aabbs
        near = (a[:, 0] <= hi[0]) & (a[:, 2] >= lo[0]) & (a[:, 1] <= hi[1]) & (a[:, 3] >= lo[1])
        lanes = [lane for lane, keep in zip(self.roadmap.lanes, near) if keep]
        zero = np.zeros(2)
        du, _ = ego_to_world(self._ground_du, 0.0, zero, pose[2])  # rotation only: footprint vectors, world frame
        dv, _ = ego_to_world(self._ground_dv, 0.0, zero, pose[2])
        cls = ground_classes(lanes, xy, cfg.marking_width, cfg.dash_on, cfg.dash_off, (du, dv),
                             cfg.marking_min_px, cfg.marking_max_width / 2, areas=self.roadmap.areas,
                             bounds=a[near] if len(lanes) > BOUNDED_LANES else None)
        scale = self._ground_clear
        if cfg.texture > 0.0:
            cell = np.floor(xy * (1.0 / cfg.texture_cell)).astype(np.int64)
            hsh = ((cell[:, 0] * 73856093) ^ (cell[:, 1] * 19349663)) & 0xFF
            jitter = (1.0 - cfg.texture) + (cfg.texture / 127.5) * hsh.astype(np.float32)  # in [1 - tex, 1 + tex]
            scale = scale * np.where(cls == MARKING, np.float32(1.0), jitter)
        return np.take(self._palette, cls, axis=0) * scale[:, None] + self._ground_fogged  # (Ng, 3)

    # -- boxes ---------------------------------------------------------------------------------------------
    def _paint_boxes(self, img: np.ndarray, pose: np.ndarray, boxes: Boxes) -> tuple | None:
        """Intersect the rays with the boxes near the ego and write the nearest hits into ``img`` (N, 3). Returns
        (flat pixel indices, distances [m]) of those hits, or None without any."""
        cfg = self.config
        if len(boxes) == 0:
            return None
        half_diag = 0.5 * np.hypot(boxes.length, boxes.width)
        dist = np.hypot(boxes.xy[:, 0] - pose[0], boxes.xy[:, 1] - pose[1])
        keep = np.flatnonzero(dist - half_diag <= self._reach)
        if keep.size == 0:
            return None
        centre, heading = world_to_ego(boxes.xy[keep], boxes.heading[keep], pose[:2], pose[2])  # ego frame
        kind = np.clip(boxes.kind[keep].astype(np.int64), 0, 1)
        ext = np.stack([boxes.length[keep] / 2, boxes.width[keep] / 2, self._box_height[kind] / 2], -1)  # (M, 3)
        c, s = np.cos(heading), np.sin(heading)

        # Lambert shading of the six faces of every box, from ego-frame face normals
        zeros, ones = np.zeros_like(c), np.ones_like(c)
        normals = np.stack([np.stack([c, s, zeros], -1), np.stack([-c, -s, zeros], -1),
                            np.stack([-s, c, zeros], -1), np.stack([s, -c, zeros], -1),
                            np.stack([zeros, zeros, ones], -1), np.stack([zeros, zeros, -ones], -1)], 1)  # (M, 6, 3)
        shade = cfg.ambient + (1.0 - cfg.ambient) * np.clip(normals @ self._light, 0.0, None)  # (M, 6)
        face_colour = (self._box_colour[kind][:, None, :] * shade[..., None]).astype(np.float32)  # (M, 6, 3)

        # pixel rectangles each box can cover in each view, expanded to (pixel, rectangle) pairs
        bv, i0, j0, nrow, ncol = self._box_rectangles(centre, c, s, ext)
        if bv.size == 0:
            return None
        nv = len(VIEW_NAMES)
        view, box = bv % nv, bv // nv  # (R,)
        row_rect = np.repeat(np.arange(bv.size), nrow)  # (rows,) one entry per rectangle row
        row_i = np.arange(row_rect.size) - np.repeat(np.cumsum(nrow) - nrow, nrow) + i0[row_rect]
        row_pix = (view[row_rect] * cfg.height + row_i) * cfg.width + j0[row_rect]  # first pixel of each row
        row_n = ncol[row_rect]
        pix = np.arange(row_n.sum()) + np.repeat(row_pix - (np.cumsum(row_n) - row_n), row_n)  # (P,) flat pixel
        pr = np.repeat(row_rect, row_n)  # (P,) rectangle of each pair

        # slab test in the box's local frame; the ray origin only depends on the rectangle
        o = self._origins[view]  # (R, 3)
        cb, sb, e = c[box], s[box], ext[box]
        ox, oy = o[:, 0] - centre[box, 0], o[:, 1] - centre[box, 1]
        lo = np.stack([cb * ox + sb * oy, -sb * ox + cb * oy, o[:, 2] - e[:, 2]], -1)  # (R, 3) local origin
        par = np.concatenate([cb[:, None], sb[:, None], -e - lo, e - lo], 1).astype(np.float32).T  # (8, R)
        cp, sp, ax, ay, az, bx, by, bz = np.take(par, pr, axis=1)  # each (P,) float32
        dx, dy = self._dx[pix], self._dy[pix]
        ldx, ldy = cp * dx + sp * dy, cp * dy - sp * dx  # ray direction in the box frame
        with np.errstate(divide="ignore", invalid="ignore"):
            ix, iy, iz = 1.0 / ldx, 1.0 / ldy, self._inv_dz[pix]
            tx1, tx2, ty1, ty2, tz1, tz2 = ax * ix, bx * ix, ay * iy, by * iy, az * iz, bz * iz
            tminx, tminy, tminz = np.minimum(tx1, tx2), np.minimum(ty1, ty2), np.minimum(tz1, tz2)
            tnear = np.maximum(np.maximum(tminx, tminy), tminz)
            tfar = np.minimum(np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2)), np.maximum(tz1, tz2))
            hit = np.flatnonzero((tnear <= tfar) & (tnear > 0.0) & (tnear < self._t_limit[pix]))
        if hit.size == 0:
            return None
        t, pix, rect = tnear[hit], pix[hit], pr[hit]
        on_x, on_y = tminx[hit] == t, tminy[hit] == t
        face = np.where(on_x, np.where(ldx[hit] < 0, 0, 1),
                        np.where(on_y, np.where(ldy[hit] < 0, 2, 3), np.where(self._dz[pix] < 0, 4, 5)))
        # nearest hit per pixel (z-buffer)
        depth = np.full(self._dx.shape, np.inf, dtype=np.float32)
        np.minimum.at(depth, pix, t)
        win = t == depth[pix]
        t, pix, face, rect = t[win], pix[win], face[win], rect[win]
        col = face_colour[box[rect], face]  # (Hits, 3)
        img[pix] = col + self._fog(t)[:, None] * (self._horizon - col)
        return pix, t

    def _box_rectangles(self, centre: np.ndarray, c: np.ndarray, s: np.ndarray, ext: np.ndarray):
        """Pixel rectangles covering each (box, view) projection, clipped to the image; empty ones dropped.

        Returns ``bv`` (R,) = box * V + view, and the rectangles' top row ``i0``, left column ``j0``, row and column
        counts ``nrow``, ``ncol`` (R,).
        """
        cfg = self.config
        fx = _CORNER_SIGNS[:, 0] * ext[:, 0:1]  # (M, 4)
        fy = _CORNER_SIGNS[:, 1] * ext[:, 1:2]
        px = centre[:, 0:1] + c[:, None] * fx - s[:, None] * fy
        py = centre[:, 1:2] + s[:, None] * fx + c[:, None] * fy
        m = centre.shape[0]
        corners = np.empty((m, 8, 3))
        corners[:, :4, 0], corners[:, 4:, 0] = px, px
        corners[:, :4, 1], corners[:, 4:, 1] = py, py
        corners[:, :4, 2], corners[:, 4:, 2] = 0.0, 2.0 * ext[:, 2:3]
        rel = corners[:, None] - self._origins[None, :, None]  # (M, V, 8, 3)
        cam = rel @ self._basis.transpose(0, 2, 1)[None]  # (M, V, 8, 3) camera (right, down, forward)
        x, y, z = cam[..., 0], cam[..., 1], cam[..., 2]
        a, b = _EDGES[:, 0], _EDGES[:, 1]
        za, zb = z[..., a], z[..., b]
        cross = (za - _NEAR) * (zb - _NEAR) < 0.0  # edge pierces the near plane: keep its crossing point
        wgt = (_NEAR - za) / np.where(cross, zb - za, 1.0)
        xs = np.concatenate([x, x[..., a] + wgt * (x[..., b] - x[..., a])], -1)  # (M, V, 20)
        ys = np.concatenate([y, y[..., a] + wgt * (y[..., b] - y[..., a])], -1)
        zs = np.concatenate([z, np.full(cross.shape, _NEAR)], -1)
        valid = np.concatenate([z >= _NEAR, cross], -1)
        zs = np.where(valid, zs, 1.0)
        f = self.focal[None, :, None]  # (1, V, 1) each view's focal length [px]
        u = f * xs / zs + cfg.width / 2
        v = f * ys / zs + cfg.height / 2
        umin, umax = np.where(valid, u, np.inf).min(-1), np.where(valid, u, -np.inf).max(-1)
        vmin, vmax = np.where(valid, v, np.inf).min(-1), np.where(valid, v, -np.inf).max(-1)
        j0 = np.clip(np.floor(umin), 0, cfg.width).astype(np.int64).reshape(-1)
        j1 = np.clip(np.floor(umax) + 1, 0, cfg.width).astype(np.int64).reshape(-1)
        i0 = np.clip(np.floor(vmin), 0, cfg.height).astype(np.int64).reshape(-1)
        i1 = np.clip(np.floor(vmax) + 1, 0, cfg.height).astype(np.int64).reshape(-1)
        bv = np.flatnonzero(valid.any(-1).reshape(-1) & (j1 > j0) & (i1 > i0))
        return bv, i0[bv], j0[bv], (i1 - i0)[bv], (j1 - j0)[bv]


def _benchmark(n_boxes: int = 20, repeats: int = 200, seed: int = 0) -> float:
    """Mean render time [ms] of the four default views on a straight 3-lane road with ``n_boxes`` vehicles spread
    60 m behind to 80 m ahead of the ego (run ``OMP_NUM_THREADS=1 python -m editwm_env.render.cameras``)."""
    import time

    from highway_env.road.road import RoadNetwork

    rig = CameraRig(CameraConfig(), RoadMap.from_network(RoadNetwork.straight_road_network(3)))
    rng = np.random.default_rng(seed)
    xy = np.stack([200.0 + rng.uniform(-60.0, 80.0, n_boxes), 4.0 * rng.integers(0, 3, n_boxes)], -1)
    boxes = Boxes(xy, np.zeros(n_boxes), np.full(n_boxes, 5.0), np.full(n_boxes, 2.0), np.full(n_boxes, 25.0),
                  np.zeros(n_boxes, dtype=np.int64))
    ego = np.array([200.0, 4.0, 0.0])
    for _ in range(10):
        rig.render(ego, boxes)
    start = time.perf_counter()
    for _ in range(repeats):
        rig.render(ego, boxes)
    return (time.perf_counter() - start) / repeats * 1e3


if __name__ == "__main__":
    cfg = CameraConfig()
    print(f"CameraRig.render, 4 views {cfg.height}x{cfg.width}, 20 boxes: {_benchmark():.2f} ms")
