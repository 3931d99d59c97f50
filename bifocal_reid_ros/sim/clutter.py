"""Static clutter of the simulated world.

Static non-person objects of the simulated world (clutter): poles, bins, boxes, walls, bushes,
signs and parked vehicles, textured, so that detectors can be wrong and people can be occluded.

Every object is a union of parts, each an upright cylinder or an upright box (rotated by the
object's yaw about the vertical) standing on the ground or raised (``z0``). Kinds and their
default sizes [m] (``size`` overrides: boxes [width, depth, height], cylinders [radius, height]):

=========  =========================================================
pole       cylinder r 0.06, 3.0 tall (lamp post)
bin        cylinder r 0.30, 0.95 tall
box        box 0.8 x 0.6 x 0.7
wall       box 4.0 x 0.3 x 2.0
bush       cylinder r 0.7, 1.1 tall (leafy texture)
sign       pole r 0.04 2.5 tall + a 0.6 x 0.05 x 0.6 plate at 1.9-2.5 m
car        box 4.2 x 1.8 x 1.45 (parked)
=========  =========================================================

Textures are procedural per kind (seeded by the object's index), periodic in metres on the
object's surface, so they stay sharp at any distance (mip level chosen per object by its
projected size).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .textures import _smooth_noise

KINDS = ("pole", "bin", "box", "wall", "bush", "sign", "car")
TEXTURE_TILE_M = 1.0     # a texture tile covers 1 m x 1 m of surface
TEXTURE_TEXELS = 128


@dataclass(frozen=True)
class Part:
    """One solid part of a clutter object: cylinder or box, its size and bottom height."""

    shape: str            # "cylinder" | "box"
    size: tuple           # cylinder (radius, height); box (width, depth, height)
    z0: float = 0.0       # bottom above the ground [m]


def _parts(kind: str, size) -> tuple:
    if kind == "pole":
        return (Part("cylinder", tuple(size or (0.06, 3.0))),)
    if kind == "bin":
        return (Part("cylinder", tuple(size or (0.30, 0.95))),)
    if kind == "bush":
        return (Part("cylinder", tuple(size or (0.7, 1.1))),)
    if kind == "box":
        return (Part("box", tuple(size or (0.8, 0.6, 0.7))),)
    if kind == "wall":
        return (Part("box", tuple(size or (4.0, 0.3, 2.0))),)
    if kind == "car":
        return (Part("box", tuple(size or (4.2, 1.8, 1.45))),)
    if kind == "sign":
        h = (size or (2.5,))[0]
        return (Part("cylinder", (0.04, h)), Part("box", (0.6, 0.05, 0.6), h - 0.6))
    raise ValueError(f"kind: expected one of {', '.join(KINDS)}, got {kind!r}")


_SIZE_LENGTH = {"pole": 2, "bin": 2, "bush": 2, "box": 3, "wall": 3, "car": 3, "sign": 1}


@dataclass(frozen=True, eq=False)
class Obstacle:
    """One clutter object at ground position (x, y) [m], yaw [rad] about the vertical."""

    kind: str
    x: float
    y: float
    yaw_rad: float = 0.0
    size: tuple | None = None
    seed: int = 0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind: expected one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.size is not None:
            if len(self.size) != _SIZE_LENGTH[self.kind] or not all(math.isfinite(v) and v > 0 for v in self.size):
                raise ValueError(f"size of a {self.kind}: expected {_SIZE_LENGTH[self.kind]} positive numbers, "
                                 f"got {list(self.size)!r}")

    @property
    def parts(self) -> tuple:
        """Return the parts the object is made of."""
        return _parts(self.kind, self.size)

    def texture(self) -> np.ndarray:
        """RGB float32 periodic tile of this object's surface."""
        return _texture(self.kind, self.seed)

    def corners(self) -> np.ndarray:
        """Points bounding the object (world frame, (N, 3)), for its image bounds."""
        out = []
        for p in self.parts:
            if p.shape == "cylinder":
                r, h = p.size
                a = np.linspace(0, 2 * math.pi, 16, endpoint=False)
                ring = np.stack([self.x + r * np.cos(a), self.y + r * np.sin(a)], -1)
            else:
                w, d, h = p.size
                c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
                local = np.array([[-d / 2, -w / 2], [d / 2, -w / 2], [d / 2, w / 2], [-d / 2, w / 2]])
                ring = local @ np.array([[c, s], [-s, c]]) + [self.x, self.y]
            for z in np.linspace(p.z0, p.z0 + h, 5):
                out.append(np.column_stack([ring, np.full(len(ring), z)]))
        return np.concatenate(out)


def _texture(kind: str, seed: int) -> np.ndarray:
    rng = np.random.default_rng([seed, KINDS.index(kind)])
    n = TEXTURE_TEXELS
    noise = _smooth_noise(rng, (n, n), 1.5).astype(np.float32)
    base = {"pole": (90, 95, 100), "bin": (40, 90, 50), "box": (160, 120, 70), "wall": (170, 160, 150),
            "bush": (50, 110, 40), "sign": (200, 200, 205), "car": tuple(rng.uniform(30, 220, 3))}[kind]
    image = np.empty((n, n, 3), np.float32)
    image[:] = np.asarray(base, np.float32) * rng.uniform(0.85, 1.15)
    grain = {"bush": 40.0, "wall": 14.0}.get(kind, 10.0)
    image += grain * noise[..., None]
    if kind == "wall":  # bricks
        rows = (np.arange(n) % 16) < 2
        image[rows] *= 0.6
        cols = ((np.arange(n)[None, :] + 16 * ((np.arange(n)[:, None] // 16) % 2)) % 32) < 2
        image[cols] *= 0.6
    elif kind == "sign":  # a dark symbol band
        image[n // 3: 2 * n // 3, n // 4: 3 * n // 4] = (30, 60, 160)
    elif kind == "car":  # windows band
        image[: n // 3] *= 0.35
    elif kind == "box":  # tape stripe
        image[n // 2 - 4: n // 2 + 4] = (200, 190, 160)
    return np.clip(image, 0, 255)


def intersect(obstacle: Obstacle, origin: np.ndarray, rays: np.ndarray, valid: np.ndarray):
    """(distance t along each ray, surface coordinates (s, z) [m]) of the nearest hit; t = inf: miss."""
    t_best = np.full(rays.shape[:-1], np.inf)
    s_best = np.zeros(rays.shape[:-1])
    z_best = np.zeros(rays.shape[:-1])
    d = rays.astype(np.float64)
    for p in obstacle.parts:
        if p.shape == "cylinder":
            t, s, z = _cylinder(obstacle, p, origin, d)
        else:
            t, s, z = _box(obstacle, p, origin, d)
        better = valid & (t < t_best)
        t_best = np.where(better, t, t_best)
        s_best = np.where(better, s, s_best)
        z_best = np.where(better, z, z_best)
    return t_best, s_best, z_best


def _cylinder(ob: Obstacle, p: Part, origin, d):
    r, h = p.size
    ox, oy, oz = origin[0] - ob.x, origin[1] - ob.y, origin[2]
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    a = dx * dx + dy * dy
    half_b = ox * dx + oy * dy
    disc = half_b * half_b - a * (ox * ox + oy * oy - r * r)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-half_b - np.sqrt(disc)) / a
        z = oz + t * dz
        side = (disc >= 0) & (t > 0) & (z >= p.z0) & (z <= p.z0 + h)
        t = np.where(side, t, np.inf)
        s = r * np.arctan2(oy + t * dy, ox + t * dx)
        t_cap = (p.z0 + h - oz) / dz
        qx, qy = ox + t_cap * dx, oy + t_cap * dy
    cap = (t_cap > 0) & (qx * qx + qy * qy <= r * r) & (t_cap < t)
    return np.where(cap, t_cap, t), np.where(cap, qx, s), np.where(cap, qy, z)


def _box(ob: Obstacle, p: Part, origin, d):
    w, dep, h = p.size
    c, s_ = math.cos(ob.yaw_rad), math.sin(ob.yaw_rad)
    # Into the box frame: x along its depth (the yaw direction), y along its width, z up.
    o = np.array([c * (origin[0] - ob.x) + s_ * (origin[1] - ob.y), -s_ * (origin[0] - ob.x) + c * (origin[1] - ob.y),
                  origin[2] - p.z0 - h / 2])
    dl = np.stack([c * d[..., 0] + s_ * d[..., 1], -s_ * d[..., 0] + c * d[..., 1], d[..., 2]], -1)
    half = np.array([dep / 2, w / 2, h / 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o) / dl
        t2 = (half - o) / dl
    t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
    hit = (t_near <= t_far) & (t_near > 0)
    t = np.where(hit, t_near, np.inf)
    q = o + np.where(hit, t, 0.0)[..., None] * dl
    # Surface coordinate across the face that was hit (y on the long faces, x on the ends) and height.
    on_end = np.abs(np.abs(q[..., 0]) - half[0]) < np.abs(np.abs(q[..., 1]) - half[1])
    s = np.where(on_end, q[..., 1], q[..., 0])
    return t, s, q[..., 2] + h / 2 + p.z0


def shade(obstacle: Obstacle, s: np.ndarray, z: np.ndarray, texel_m: np.ndarray) -> np.ndarray:
    """Texture radiance at surface coordinates (s, z) [m]; ``texel_m``: footprint of a pixel [m]."""
    tile = obstacle.texture()
    level = int(np.clip(np.floor(np.log2(max(float(np.median(texel_m)) / (TEXTURE_TILE_M / TEXTURE_TEXELS), 1.0))),
                        0, 6))
    for _ in range(level):
        tile = cv2.resize(tile, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    n = tile.shape[0]
    u = (np.mod(s, TEXTURE_TILE_M) / TEXTURE_TILE_M * n - 0.5).astype(np.float32)
    v = (np.mod(-z, TEXTURE_TILE_M) / TEXTURE_TILE_M * n - 0.5).astype(np.float32)
    return cv2.remap(tile, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
