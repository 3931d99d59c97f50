"""Ray-casting renderer of the bifocal rig: both views, depth, labels and ground truth.

Per rig, once: every pixel's ray (camera model ``unproject``) in the world frame, and the
ground (static relative to the rig) intersected, textured (mip-mapped against aliasing)
and cached with its depth. Per frame: each person's round-topped cylinder is intersected analytically
with only the rays inside its projected bounding box, nearest hit wins (z-buffer on depth),
the texture is looked up with ``cv2.remap``, and the sensor model adds light-level
dependent noise. Static clutter (sim/clutter.py) is rendered into the cached background once
per set of obstacles, so it occludes people through the same z-buffer and costs nothing per
frame. Depth is Z along each camera's optical axis, inf where a ray hits nothing (sky, or
outside the fisheye's 180 deg image circle).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..rig.camera_model import CameraModel
from ..rig.rig import Rig
from . import clutter
from .body import intersect_capsules
from .sensor import SensorModel
from .textures import GROUND_TEXELS, GROUND_TILE_M, ground_texture
from .world import (PERSON_RADIUS_M, CameraPose, Person, WorldState, camera_poses, facing_direction,
                    relative_heading, top_radius_m)

VIEWS = ("fisheye", "rectilinear")
SKY_RADIANCE = (175.0, 195.0, 220.0)
NO_PERSON = -1
# Silhouette samples used to bound a person in the image: angles x heights on the cylinder.
_BOUND_ANGLES = 24
_BOUND_HEIGHTS = 9
_BOUND_MARGIN_PX = 2
_BOUND_MARGIN_FRACTION = 0.05  # the surface bulges between samples (fisheye distortion)
_MAX_CACHED_RIGS = 4


@dataclass(frozen=True, eq=False)
class PersonTruth:
    """Ground truth of one person in one view.

    ``box`` (x, y, w, h) bounds the person's rendered pixels; ``fully_visible``: the whole
    person lies inside the view (field of view only, occlusion aside); ``visible_fraction``:
    rendered pixels over the pixels the person would cover without other people in front.
    ``foot`` / ``head`` are the axis points on the ground and at the person's height, in the
    rectilinear optical frame [m].
    """

    id: str
    label: int
    box: tuple
    fully_visible: bool
    visible_fraction: float
    pixel_count: int
    height_m: float
    foot: np.ndarray
    head: np.ndarray


@dataclass(frozen=True, eq=False)
class SimFrame:
    """One rendered pair. Images are RGB uint8 (H, W, 3); per-view maps are keyed by view name.

    ``depth``: float32 Z [m] (inf: nothing hit); ``labels``: int16 index into the world
    state's people (NO_PERSON elsewhere); ``people``: tuple of PersonTruth per view, visible
    people only.
    """

    fisheye: np.ndarray
    rectilinear: np.ndarray
    depth: dict
    labels: dict
    people: dict
    t: float = 0.0


def scaled_rig(rig: Rig, factor: float) -> Rig:
    """Return the rig with both images resampled by ``factor`` (e.g. 0.25 for quick previews/tests)."""
    def scale(cam: CameraModel) -> CameraModel:
        # Pixel centres sit at integer coordinates: the image edge is at -0.5.
        return dataclasses.replace(
            cam, width=max(1, round(cam.width * factor)), height=max(1, round(cam.height * factor)),
            fx=cam.fx * factor, fy=cam.fy * factor,
            cx=(cam.cx + 0.5) * factor - 0.5, cy=(cam.cy + 0.5) * factor - 0.5)
    return Rig(scale(rig.fisheye), scale(rig.rectilinear), rig.rotation, rig.translation, rig.mounting)


def _pixel_grid(cam: CameraModel) -> np.ndarray:
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
    return np.stack([u, v], axis=-1)


def _pixel_angle(rays: np.ndarray) -> np.ndarray:
    """Angle [rad] subtended by each pixel (geometric mean of the two axes)."""
    du = np.linalg.norm(np.diff(rays, axis=1), axis=-1)
    dv = np.linalg.norm(np.diff(rays, axis=0), axis=-1)
    du = np.concatenate([du, du[:, -1:]], axis=1)
    dv = np.concatenate([dv, dv[-1:]], axis=0)
    return np.sqrt(du * dv)


class _View:
    """Per-camera precomputation: rays, and the ground radiance and depth behind the people."""

    def __init__(self, cam: CameraModel, pose: CameraPose, pyramid: list):
        self.camera = cam
        self.pose = pose
        rays = cam.unproject(_pixel_grid(cam))
        # The lens sees a hemisphere at most (180 deg fisheye); NaN: outside the model.
        self.valid = np.isfinite(rays).all(axis=-1) & (np.nan_to_num(rays[..., 2]) > 0)
        rays[~self.valid] = 0.0
        world = rays @ pose.rotation  # d_world = R^T d_camera, as row vectors
        self.rays_world = world.astype(np.float32)
        self.ray_z = rays[..., 2].astype(np.float32)
        self.ground_radiance, self.ground_depth = self._ground(world, rays[..., 2], pyramid)
        self._pixel_angle = _pixel_angle(world).astype(np.float32)
        self._background = ((), self.ground_radiance, self.ground_depth)  # (obstacles, radiance, depth)
        self._ground_sigma = (None, None)  # ((sensor, lux, obstacles), noise sigma of the background)

    def background(self, obstacles: tuple):
        """(radiance, depth) of the ground with ``obstacles`` on it (kept until they change)."""
        if self._background[0] != obstacles:
            radiance, depth = self.ground_radiance.copy(), self.ground_depth.copy()
            for ob in obstacles:
                self._draw_obstacle(ob, radiance, depth)
            self._background = (obstacles, radiance, depth)
        return self._background[1], self._background[2]

    def _draw_obstacle(self, ob, radiance, depth):
        points = self.pose.to_camera(ob.corners())
        if np.all(points[:, 2] <= 0):
            return
        h, w = depth.shape
        if np.any(points[:, 2] <= 0):
            u0, v0, u1, v1 = 0, 0, w, h
        else:
            pix = self.camera.project(points)
            pix = pix[np.isfinite(pix).all(axis=1)]
            if not len(pix):
                return
            lo, hi = np.floor(pix.min(axis=0)) - 2, np.ceil(pix.max(axis=0)) + 2
            u0, v0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
            u1, v1 = min(int(hi[0]), w), min(int(hi[1]), h)
            if u0 >= u1 or v0 >= v1:
                return
        box = np.s_[v0:v1, u0:u1]
        t, s, z = clutter.intersect(ob, self.pose.centre, self.rays_world[box], self.valid[box])
        zc = t * self.ray_z[box]
        front = np.isfinite(t) & (zc < depth[box])
        if not front.any():
            return
        sample = clutter.shade(ob, s, z, np.where(front, t, 0.0) * self._pixel_angle[box])
        radiance[box][front] = sample[front]
        depth[box][front] = zc[front]

    def ground_sigma(self, sensor: SensorModel, lux: float) -> np.ndarray:
        """Return the noise sigma of the background radiance at ``lux``.

        The sensor's noise sigma of the background radiance at ``lux`` (kept: it only changes with
        the light and the obstacles).
        """
        key = (sensor, lux, self._background[0])
        if self._ground_sigma[0] != key:
            self._ground_sigma = (key, sensor.noise_sigma(self._background[1], lux))
        return self._ground_sigma[1]

    def _ground(self, world: np.ndarray, ray_z: np.ndarray, pyramid: list):
        height = self.pose.centre[2]
        dz = world[..., 2]
        hit = self.valid & (dz < -1e-9)
        t = np.where(hit, height / np.where(hit, -dz, 1.0), 0.0)
        depth = np.where(hit, t * ray_z, np.inf).astype(np.float32)
        texel_m = GROUND_TILE_M / GROUND_TEXELS
        x = self.pose.centre[0] + t * world[..., 0]
        y = self.pose.centre[1] + t * world[..., 1]
        u = np.mod(x, GROUND_TILE_M) / texel_m
        v = np.mod(y, GROUND_TILE_M) / texel_m
        # Mip level from the pixel footprint on the ground, stretched by the grazing angle.
        with np.errstate(divide="ignore", invalid="ignore"):
            footprint = np.where(hit, t * _pixel_angle(world) / np.sqrt(np.abs(dz)), 1.0)
        level = np.clip(np.log2(np.maximum(footprint / texel_m, 1e-9)), 0, len(pyramid) - 1)
        radiance = np.zeros(world.shape, dtype=np.float32)
        for k, texture in enumerate(pyramid):
            weight = np.maximum(0.0, 1.0 - np.abs(level - k)).astype(np.float32)
            s = 2.0 ** -k
            sample = cv2.remap(texture, (u * s - 0.5).astype(np.float32), (v * s - 0.5).astype(np.float32),
                               cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            radiance += weight[..., None] * sample
        radiance[~hit] = SKY_RADIANCE
        radiance[~self.valid] = 0.0  # no light outside the lens's image circle
        return radiance, depth

    def person_bounds(self, person: Person):
        """(pixel box (u0, v0, u1, v1) or None, whole person inside the view)."""
        if person.body is None:
            angles = np.linspace(0.0, 2.0 * math.pi, _BOUND_ANGLES, endpoint=False)
            heights = np.linspace(0.0, person.height_m, _BOUND_HEIGHTS)
            a, z = np.meshgrid(angles, heights)
            outline = np.stack([person.x + PERSON_RADIUS_M * np.cos(a), person.y + PERSON_RADIUS_M * np.sin(a), z],
                               axis=-1).reshape(-1, 3)
        else:  # the corners of a cube of the capsule's radius around each segment end
            segments, radii = person.capsules()
            corners = np.array(np.meshgrid([-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0])).reshape(3, -1).T
            outline = (segments[:, :, None, :] + radii[:, None, None, None] * corners).reshape(-1, 3)
        points = self.pose.to_camera(outline)
        pix = self.camera.project(points)
        finite = np.isfinite(pix).all(axis=-1) & (points[:, 2] > 0)
        if not finite.any():
            return None, False
        whole = bool(finite.all() and self.camera.contains(pix).all())
        w, h = self.camera.width, self.camera.height
        if not finite.all():  # partly behind the lens: no tight bound, test every ray
            return (0, 0, w, h), False
        lo, hi = pix.min(axis=0), pix.max(axis=0)
        margin = _BOUND_MARGIN_PX + _BOUND_MARGIN_FRACTION * (hi - lo)
        u0, v0 = (int(c) for c in np.floor(lo - margin))
        u1, v1 = (int(c) + 1 for c in np.ceil(hi + margin))
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
        if u0 >= u1 or v0 >= v1:
            return None, False
        return (u0, v0, u1, v1), whole


def _intersect(rays: np.ndarray, valid: np.ndarray, centre: np.ndarray, person: Person) -> np.ndarray:
    """Distance along each world ray to the person's cylinder (side or rounded top) or body; inf: miss."""
    if person.body is not None:
        return np.where(valid, intersect_capsules(centre, rays, *person.capsules()), np.inf)
    d = rays.astype(np.float64)
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    ox, oy, oz = centre[0] - person.x, centre[1] - person.y, centre[2]
    r, shoulder = PERSON_RADIUS_M, person.height_m - top_radius_m(person.height_m)
    a = dx * dx + dy * dy
    half_b = ox * dx + oy * dy
    disc = half_b * half_b - a * (ox * ox + oy * oy - r * r)
    # The top: a hemisphere on the side's upper edge, its pole at the person's height.
    rt, ot = top_radius_m(person.height_m), oz - shoulder
    half_b_top = half_b + ot * dz
    disc_top = half_b_top * half_b_top - (a + dz * dz) * (ox * ox + oy * oy + ot * ot - rt * rt)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-half_b - np.sqrt(disc)) / a  # the nearer root: where the ray enters
        z_side = oz + t_side * dz
        t = np.where(valid & (disc >= 0) & (t_side > 0) & (z_side >= 0) & (z_side <= shoulder), t_side, np.inf)
        t_top = (-half_b_top - np.sqrt(disc_top)) / (a + dz * dz)
        z_top = oz + t_top * dz
    top = valid & (disc_top >= 0) & (t_top > 0) & (z_top >= shoulder) & (t_top < t)
    return np.where(top, t_top, t)


def _texture_for(person: Person, rig: Rig, box_height_px: int) -> np.ndarray:
    """Float32 texture, pre-shrunk to about the projected size so the lookup does not alias."""
    texture = person.appearance.texture(relative_heading(person, rig))
    rows, cols = texture.shape[:2]
    if box_height_px < rows:
        s = box_height_px / rows
        texture = cv2.resize(texture, (max(2, round(cols * s)), max(2, round(rows * s))),
                             interpolation=cv2.INTER_AREA)
    return texture.astype(np.float32)


class RigRenderer:
    """Renders world states for one rig; holds the per-rig ray and ground caches."""

    def __init__(self, rig: Rig, sensor: SensorModel = SensorModel()):
        self.rig = rig
        self.sensor = sensor
        base = ground_texture()
        pyramid = [base]
        while pyramid[-1].shape[0] > 4:  # exact 2x2 averaging keeps the tile periodic
            pyramid.append(cv2.resize(pyramid[-1], None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
        poses = camera_poses(rig)
        self.views = {name: _View(rig.camera(name), poses[name], pyramid) for name in VIEWS}
        self._to_rectilinear = poses["rectilinear"]

    def render(self, world: WorldState, lux: float, rng: np.random.Generator) -> SimFrame:
        """Render both views of ``world`` at illuminance ``lux`` [lx], noise drawn from ``rng``."""
        images, depths, labels, truths = {}, {}, {}, {}
        for name in VIEWS:
            images[name], depths[name], labels[name], truths[name] = self._render_view(
                self.views[name], world, lux, rng)
        return SimFrame(images["fisheye"], images["rectilinear"], depths, labels, truths, world.t)

    def _render_view(self, view: _View, world: WorldState, lux: float, rng: np.random.Generator):
        background, background_depth = view.background(tuple(world.obstacles))
        radiance = background.copy()
        depth = background_depth.copy()
        labels = np.full(depth.shape, NO_PERSON, dtype=np.int16)
        drawn = []
        for k, person in enumerate(world.people):
            box, whole = view.person_bounds(person)
            if box is None:
                continue
            u0, v0, u1, v1 = box
            t = _intersect(view.rays_world[v0:v1, u0:u1], view.valid[v0:v1, u0:u1], view.pose.centre, person)
            z = t * view.ray_z[v0:v1, u0:u1]
            depth_box = depth[v0:v1, u0:u1]
            hits = np.isfinite(t)
            front = hits & (z < depth_box)
            if front.any():
                self._shade(view, person, box, t, front, radiance[v0:v1, u0:u1])
                depth_box[front] = z[front]
                labels[v0:v1, u0:u1][front] = k
            drawn.append((k, person, box, whole, int(hits.sum())))
        truths = tuple(t for t in (self._truth(labels, *d) for d in drawn) if t is not None)
        # Only the people's boxes differ from the static ground, whose noise sigma is kept.
        pixels = self.sensor.expose(radiance, lux, rng, view.ground_sigma(self.sensor, lux), [d[2] for d in drawn])
        return pixels, depth, labels, truths

    def _shade(self, view: _View, person: Person, box, t, front, radiance_box):
        u0, v0, u1, v1 = box
        rays = view.rays_world[v0:v1, u0:u1]
        t = np.where(front, t, 0.0)
        centre = view.pose.centre
        px = centre[0] - person.x + t * rays[..., 0]
        py = centre[1] - person.y + t * rays[..., 1]
        pz = centre[2] + t * rays[..., 2]
        f = facing_direction(person, self.rig)
        # Lateral position across the textured front, -1 (viewer's left) .. +1 (right);
        # the viewer faces -f, so its right is (-f) x z = (-f_y, f_x).
        lateral = np.clip((px * -f[1] + py * f[0]) / PERSON_RADIUS_M, -1.0, 1.0)
        texture = _texture_for(person, self.rig, v1 - v0)
        rows, cols = texture.shape[:2]
        map_u = ((0.5 + 0.5 * lateral) * cols - 0.5).astype(np.float32)
        map_v = ((1.0 - np.clip(pz / person.top_m, 0.0, 1.0)) * rows - 0.5).astype(np.float32)
        sample = cv2.remap(texture, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        radiance_box[front] = sample[front]

    def _truth(self, labels, k, person, box, whole, alone_pixels):
        u0, v0, u1, v1 = box
        mine = labels[v0:v1, u0:u1] == k
        count = int(mine.sum())
        if count == 0:
            return None
        rows = np.flatnonzero(mine.any(axis=1))
        cols = np.flatnonzero(mine.any(axis=0))
        pixel_box = (u0 + int(cols[0]), v0 + int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1))
        return PersonTruth(person.id, k, pixel_box, whole, count / alone_pixels, count, person.height_m,
                           self._to_rectilinear.to_camera(person.foot), self._to_rectilinear.to_camera(person.head))


def _rig_key(rig: Rig) -> tuple:
    return (rig.fisheye, rig.rectilinear, rig.rotation.tobytes(), rig.translation.tobytes(), rig.mounting)


_RENDERERS: dict = {}


def renderer_for(rig: Rig, sensor: SensorModel = SensorModel()) -> RigRenderer:
    """Return the cached renderer of ``rig`` and ``sensor`` (built on first use: rays and ground for both views)."""
    key = (_rig_key(rig), sensor)
    if key not in _RENDERERS:
        while len(_RENDERERS) >= _MAX_CACHED_RIGS:
            _RENDERERS.pop(next(iter(_RENDERERS)))
        _RENDERERS[key] = RigRenderer(rig, sensor)
    return _RENDERERS[key]


def render_pair(rig: Rig, world_state: WorldState, lux: float, rng: np.random.Generator) -> SimFrame:
    """Render the fisheye and rectilinear views of ``world_state`` (see SimFrame)."""
    return renderer_for(rig).render(world_state, lux, rng)
