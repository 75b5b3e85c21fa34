"""The run's animation (``animation.gif`` of :mod:`pip_bringup_scripts.plots`): the body in a scene.

One panel per body (the truth and the estimate side by side when the run has a truth, else the estimate alone),
every panel seen by the same camera. World frame: REP 103 (x forward, y left, z up), floor z = 0, metres, as in
``pip_msgs/msg/ContactForces.msg``. Each panel draws:

* the floor: a 0.5 m grid fixed in the world (feet that slide on the floor show as sliding over the grid) on a
  shaded disc of radius :data:`FLOOR_RADIUS_M` around the camera target, fading out towards its rim;
* the root's trail on the floor (the pelvis projected to z = 0, from the first animated frame) and the body's
  shadow (the bones projected to z = 0);
* the 23 bones, far ones first, left limbs dark and right limbs light, line width by distance;
* the feet in contact: a green dot on the foot joint (truth: ``metrics.foot_contact_labels``; physics: a sole point
  in contact in ``/pip/contact_forces``; kinematics: C_F's probability > 0.5);
* the ground reaction force of each foot (physics): an arrow from the foot's centre of pressure, 1 m per body
  weight m g (:data:`ARROW_M_PER_WEIGHT`).

The camera is a pinhole camera (:class:`Camera`) looking at the point :data:`TARGET_HEIGHT_M` above the floor under
the panel's root, averaged over :data:`FOLLOW_WINDOW_S` (so a long walk stays in view and the steps do not shake
it), from :data:`ELEVATION_DEG` above the floor and :data:`AZIMUTH_FROM_TRAVEL_DEG` from the direction of travel
(to its right; start to end of the animated frames; x forward when the body stays in place). A label gives the
time and frame.
Matplotlib draws each frame on the Agg canvas; Pillow quantises it to an adaptive palette and writes the GIF.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

FLOOR_RADIUS_M = 3.5
GRID_STEP_M = 0.5
TARGET_HEIGHT_M = 0.75
ELEVATION_DEG = 24.0
AZIMUTH_FROM_TRAVEL_DEG = -65.0
DISTANCE_M = 5.0
#: half the image height, m at the target's distance
HALF_HEIGHT_M = 1.25
FOLLOW_WINDOW_S = 1.0
ARROW_M_PER_WEIGHT = 1.0
PANEL_SIZE_IN = (4.3, 4.2)
DPI = 100
PALETTE_COLOURS = 128
CONTACT_COLOUR = "#1a9641"
FORCE_COLOUR = "#d7191c"
FOOT_JOINTS = (10, 11)      # skeleton.JOINT_NAMES: left_foot, right_foot
HEAD_JOINT = 15


@dataclass
class Body:
    """One panel's body over the run's frames (NaN rows where it has no frame).

    ``pos`` (N, 24, 3) global joint positions, m, world; ``contact`` (N, 2) bool per foot (left, right) or None;
    ``cop`` (N, 2, 3) each foot's centre of pressure on the floor, m, world (NaN without load) and ``force``
    (N, 2, 3) each foot's ground reaction force on the body, N, world, both or neither."""

    title: str
    colour: str
    pos: np.ndarray
    contact: np.ndarray | None = None
    cop: np.ndarray | None = None
    force: np.ndarray | None = None


@dataclass(frozen=True)
class Camera:
    """Pinhole camera at ``distance`` m from the target, ``azimuth`` rad (world xy direction target -> camera),
    ``elevation`` rad above the floor plane; image coordinates = camera-frame (right, up) / depth."""

    azimuth: float
    elevation: float = math.radians(ELEVATION_DEG)
    distance: float = DISTANCE_M

    def pose(self, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(camera centre (3,) m world, rotation (3, 3) whose rows are the camera's right, up, forward axes)."""
        ce, se = math.cos(self.elevation), math.sin(self.elevation)
        back = np.array([ce * math.cos(self.azimuth), ce * math.sin(self.azimuth), se])
        forward = -back
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        return target + self.distance * back, np.stack([right, np.cross(right, forward), forward])

    @staticmethod
    def project(points: np.ndarray, centre: np.ndarray, axes: np.ndarray,
                near: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
        """(image points (..., 2), depth (..., ) m) of world ``points`` (..., 3); NaN nearer than ``near`` m."""
        cam = (np.asarray(points, dtype=float) - centre) @ axes.T
        depth = cam[..., 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            uv = cam[..., :2] / depth[..., None]
        uv[~(depth > near)] = np.nan
        return uv, depth


# ------------------------------------------------------------------------------------------ the camera


def follow_targets(root: np.ndarray, frames: list[int], window: int) -> np.ndarray:
    """Camera targets (F, 3), m world: the root's x, y averaged over +-``window`` frames around each of
    ``frames`` (finite rows only; the last known target where none), z = :data:`TARGET_HEIGHT_M`."""
    out = np.zeros((len(frames), 3))
    last = np.zeros(2)
    for i, k in enumerate(frames):
        seg = root[max(0, k - window):k + window + 1, :2]
        seg = seg[np.all(np.isfinite(seg), axis=1)]
        last = seg.mean(axis=0) if len(seg) else last
        out[i, :2] = last
    out[:, 2] = TARGET_HEIGHT_M
    return out


def travel_azimuth(root: np.ndarray, frames: list[int]) -> float:
    """Camera azimuth, rad: :data:`AZIMUTH_FROM_TRAVEL_DEG` from the direction root(first) -> root(last) of the
    animated ``frames`` (x forward when the root moves less than 0.5 m)."""
    xy = root[frames, :2]
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    heading = 0.0
    if len(xy) >= 2 and np.linalg.norm(xy[-1] - xy[0]) > 0.5:
        heading = math.atan2(*(xy[-1] - xy[0])[::-1])
    return heading + math.radians(AZIMUTH_FROM_TRAVEL_DEG)


# ------------------------------------------------------------------------------------------ the scene


def _shade(colour: str, amount: float) -> np.ndarray:
    """``colour`` as RGBA, mixed with black (``amount`` < 0) or white (> 0) by |amount|."""
    from matplotlib.colors import to_rgba

    rgba = np.array(to_rgba(colour))
    mix = 0.0 if amount < 0 else 1.0
    rgba[:3] = rgba[:3] * (1 - abs(amount)) + mix * abs(amount)
    return rgba


def bone_colours(colour: str) -> np.ndarray:
    """RGBA (23, 4) of the bones (child joints 1..23): left limbs darker, right limbs lighter than ``colour``."""
    from pip_kinematics.core.body.skeleton import JOINT_NAMES

    side = {"left": _shade(colour, -0.35), "right": _shade(colour, 0.35)}
    return np.array([side.get(JOINT_NAMES[j].split("_")[0], _shade(colour, 0.0)) for j in range(1, 24)])


def floor_segments(target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The floor grid near ``target``: (segments (S, 2, 3) m world, each :data:`GRID_STEP_M` long, on the
    world-fixed grid lines; alpha (S,) fading from the target to :data:`FLOOR_RADIUS_M`)."""
    r, s = FLOOR_RADIUS_M, GRID_STEP_M
    lines = np.arange(-r, r + 1e-9, s)
    cx, cy = np.round(target[:2] / s) * s
    a, b = np.meshgrid(lines, lines[:-1], indexing="ij")
    a, b = a.ravel(), b.ravel()
    zero = np.zeros_like(a)
    along_y = np.stack([np.stack([cx + a, cy + b, zero], -1), np.stack([cx + a, cy + b + s, zero], -1)], 1)
    along_x = np.stack([np.stack([cx + b, cy + a, zero], -1), np.stack([cx + b + s, cy + a, zero], -1)], 1)
    seg = np.concatenate([along_y, along_x])
    dist = np.linalg.norm(seg.mean(axis=1)[:, :2] - target[:2], axis=1)
    keep = dist < r
    return seg[keep], 0.55 * (1.0 - dist[keep] / r) ** 0.7


class PanelArtists:
    """The matplotlib artists of one panel, updated per frame by :meth:`draw`."""

    def __init__(self, ax, body: Body, half_w: float, half_h: float) -> None:
        from matplotlib.collections import LineCollection
        from matplotlib.patches import FancyArrowPatch, Polygon

        from pip_kinematics.core.body.skeleton import PARENTS

        self.body = body
        self.bones = np.array([(j, PARENTS[j]) for j in range(1, 24)])
        self.colours = bone_colours(body.colour)
        ax.set_xlim(-half_w, half_w)
        ax.set_ylim(-half_h, half_h)
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.text(0.03, 0.97, body.title, transform=ax.transAxes, ha="left", va="top", fontsize=11,
                weight="bold", color=_shade(body.colour, -0.3))
        self.disc = ax.add_patch(Polygon(np.zeros((2, 2)), closed=True, fc="0.90", ec="none", zorder=0))
        self.grid = ax.add_collection(LineCollection([], lw=0.8, zorder=1))
        self.trail = ax.plot([], [], color=body.colour, lw=1.6, alpha=0.65, zorder=2)[0]
        self.shadow = ax.add_collection(LineCollection([], lw=3.0, colors=[(0, 0, 0, 0.18)], zorder=2,
                                                       capstyle="round"))
        self.skeleton = ax.add_collection(LineCollection([], zorder=4, capstyle="round"))
        self.head = ax.scatter([], [], s=[], color=self.colours[HEAD_JOINT - 1], zorder=5)
        self.feet = ax.scatter([], [], s=60, color=CONTACT_COLOUR, edgecolors="k", linewidths=0.6, zorder=6)
        self.arrows = [ax.add_patch(FancyArrowPatch((0, 0), (0, 0), arrowstyle="-|>", mutation_scale=14, lw=2.2,
                                                    color=FORCE_COLOUR, zorder=7, visible=False))
                       for _ in FOOT_JOINTS]
        self.missing = ax.text(0, 0, "no frame", ha="center", va="center", color="0.4", visible=False)

    def draw(self, k: int, first: int, target: np.ndarray, camera: Camera, weight_n: float) -> None:
        """Frame ``k`` of the body (trail from frame ``first``), seen by ``camera`` looking at ``target``."""
        centre, axes = camera.pose(target)
        proj = lambda p: camera.project(p, centre, axes)[0]  # noqa: E731
        circle = np.linspace(0, 2 * np.pi, 73)
        rim = target + FLOOR_RADIUS_M * np.stack([np.cos(circle), np.sin(circle), 0 * circle], -1)
        rim[:, 2] = 0.0
        self.disc.set_xy(proj(rim))
        seg, alpha = floor_segments(target)
        self.grid.set_segments(proj(seg))
        self.grid.set_color(np.column_stack([np.full((len(alpha), 3), 0.35), alpha]))
        trail = self.body.pos[first:k + 1, 0].copy()
        trail[:, 2] = 0.002
        self.trail.set_data(*proj(trail).T)
        pos = self.body.pos[k]
        ok = bool(np.all(np.isfinite(pos)))
        self.missing.set_visible(not ok)
        if not ok:
            self._hide()
            return
        self._draw_body(pos, centre, axes, camera)
        self._draw_contacts(k, pos, proj, weight_n)

    def _hide(self) -> None:
        for coll in (self.shadow, self.skeleton):
            coll.set_segments([])
        self.head.set_offsets(np.empty((0, 2)))
        self.feet.set_offsets(np.empty((0, 2)))
        for arrow in self.arrows:
            arrow.set_visible(False)

    def _draw_body(self, pos: np.ndarray, centre: np.ndarray, axes: np.ndarray, camera: Camera) -> None:
        flat = pos.copy()
        flat[:, 2] = 0.0
        self.shadow.set_segments(camera.project(flat, centre, axes)[0][self.bones])
        uv, depth = camera.project(pos, centre, axes)
        order = np.argsort(-depth[self.bones].mean(axis=1))          # far bones first
        self.skeleton.set_segments(uv[self.bones[order]])
        self.skeleton.set_color(self.colours[order])
        self.skeleton.set_linewidth(3.4 * camera.distance / np.maximum(depth[self.bones[order, 0]], 0.5))
        self.head.set_offsets(uv[[HEAD_JOINT]])
        self.head.set_sizes([(7.0 * camera.distance / max(depth[HEAD_JOINT], 0.5)) ** 2])

    def _draw_contacts(self, k: int, pos: np.ndarray, proj, weight_n: float) -> None:
        body = self.body
        touching = [f for f in range(2) if body.contact is not None and bool(body.contact[k, f])]
        self.feet.set_offsets(proj(pos[[FOOT_JOINTS[f] for f in touching]]) if touching else np.empty((0, 2)))
        for f, arrow in enumerate(self.arrows):
            shown = False
            if body.force is not None and np.all(np.isfinite(body.cop[k, f])) \
                    and np.linalg.norm(body.force[k, f]) > 0.02 * weight_n:
                start = body.cop[k, f].copy()
                start[2] = 0.0
                ends = proj(np.stack([start, start + ARROW_M_PER_WEIGHT * body.force[k, f] / weight_n]))
                if np.all(np.isfinite(ends)):
                    arrow.set_positions(tuple(ends[0]), tuple(ends[1]))
                    shown = True
            arrow.set_visible(shown)


# --------------------------------------------------------------------------------------- the GIF


def animated_frames(t: np.ndarray, start_s: float, fps: float, max_seconds: float) -> list[int]:
    """Indices of the frames the GIF shows: every ``1 / fps`` s (frame spacing from the median of ``t``, s)
    from the first frame at or after ``start_s`` s, at most ``max_seconds`` s of them."""
    if len(t) == 0:
        return []
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0 / 60.0
    step = max(1, int(round(1.0 / (fps * dt)))) if dt > 0 else 1
    start = int(np.searchsorted(t, start_s - 1e-9))
    return list(range(start, len(t), step))[: int(max_seconds * fps)]


def _legend(bodies: list[Body], weight_n: float) -> str:
    parts = ["dark: left limbs", "green dot: foot in contact"]
    if any(b.force is not None for b in bodies):
        parts.append(f"red arrow: ground reaction force from the foot's centre of pressure, "
                     f"{ARROW_M_PER_WEIGHT:g} m = m g = {weight_n:.0f} N")
    return ";  ".join(parts + [f"grid {GRID_STEP_M:g} m"])


def render_gif(bodies: list[Body], t: np.ndarray, frames: list[int], path: str | Path, *, weight_n: float,
               fps: float = 10.0, progress: Callable[[int, int], None] | None = None) -> Path:
    """Draw ``frames`` (indices into ``t``, s, and the bodies' arrays) of ``bodies`` side by side and write them
    as a looping GIF of ``fps`` frames/s to ``path``; ``weight_n`` = m g, N. Every panel has the same camera
    (azimuth from the first body's travel), each following its own body's root."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    camera = Camera(travel_azimuth(bodies[0].pos[:, 0], frames))
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0 / 60.0
    window = max(1, int(round(FOLLOW_WINDOW_S / 2 / dt))) if dt > 0 else 30
    targets = [follow_targets(b.pos[:, 0], frames, window) for b in bodies]
    w, h = PANEL_SIZE_IN
    fig, axes = plt.subplots(1, len(bodies), figsize=(w * len(bodies), h), dpi=DPI, squeeze=False)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.07, top=0.93, wspace=0.02)
    half_h = HALF_HEIGHT_M / camera.distance
    half_w = half_h * (0.98 * w) / (0.86 * h)          # one panel's axes: 0.98 w by 0.86 h inches
    panels = [PanelArtists(ax, b, half_w, half_h) for ax, b in zip(axes[0], bodies)]
    clock = fig.text(0.01, 0.985, "", ha="left", va="top", fontsize=10, weight="bold")
    fig.text(0.5, 0.012, _legend(bodies, weight_n), ha="center", va="bottom", fontsize=7, color="0.3", wrap=True)
    images = []
    try:
        for i, k in enumerate(frames):
            for panel, target in zip(panels, targets):
                panel.draw(k, frames[0], target[i], camera, weight_n)
            clock.set_text(f"t = {t[k]:.2f} s   frame {k}")
            fig.canvas.draw()
            rgb = Image.frombuffer("RGBA", fig.canvas.get_width_height(), fig.canvas.buffer_rgba()).convert("RGB")
            images.append(rgb.quantize(PALETTE_COLOURS, method=Image.Quantize.FASTOCTREE))
            if progress:
                progress(i + 1, len(frames))
    finally:
        plt.close(fig)
    path = Path(path)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0)
    return path
