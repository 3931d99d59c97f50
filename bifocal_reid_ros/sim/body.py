"""Articulated people: a body of capsules (segments with a radius) that walks.

The ideal person (sim/world.py) is a rigid cylinder whose box top and bottom are exactly
the head and the foot. A real person's box is not: the head and neck are narrower than the
torso, arms and legs swing while walking (the box widens and narrows over a stride, the
head bobs), hair adds volume above the skull and shoe soles lift the whole body. A
``Body`` describes those per-person and per-instant parts; ``capsules`` places them in the
world for the renderer, which intersects rays with them analytically.

Proportions are fractions of the stature H (barefoot, crown of the head), after the
segment lengths of Drillis and Contini as tabulated by Winter (Biomechanics and Motor
Control of Human Movement): hip joint at 0.53 H, shoulder at 0.82 H, arm 0.44 H, chin at
0.87 H. Legs swing about the hips by ``LEG_SWING_DEG`` sin(phase), arms about the
shoulders against them; the pelvis drops so the lower foot stays on the ground, which
makes the head bob by L (1 - cos swing) (about 5 cm at 1.75 m), as walking does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

HIP_Z, SHOULDER_Z, CHIN_Z = 0.53, 0.82, 0.87          # fractions of the stature
ARM_LENGTH = 0.44
HEAD_RADIUS_M, NECK_RADIUS_M = 0.08, 0.055
TORSO_RADIUS_M = 0.16
SHOULDER_HALF_WIDTH_M, HIP_HALF_WIDTH_M = 0.19, 0.09
ARM_RADIUS_M, LEG_RADIUS_M, SHOE_RADIUS_M = 0.045, 0.07, 0.045
SHOE_LENGTH_M = 0.26
LEG_SWING_DEG, ARM_SWING_DEG = 20.0, 18.0
# Hair volume above the skull and shoe soles: uniform ranges drawn per person [m].
HAIR_RANGE_M = (0.0, 0.04)
SOLE_RANGE_M = (0.015, 0.035)


@dataclass(frozen=True)
class Build:
    """What one person adds to the stature: hair volume above the skull, shoe sole [m]."""

    hair_m: float
    sole_m: float

    @staticmethod
    def draw(rng: np.random.Generator) -> "Build":
        """Draw a build from the uniform hair and sole ranges."""
        return Build(float(rng.uniform(*HAIR_RANGE_M)), float(rng.uniform(*SOLE_RANGE_M)))


@dataclass(frozen=True)
class Body:
    """A person's build and gait at one instant; ``phase_rad`` is None when standing still."""

    build: Build
    phase_rad: float | None = None


def stride_m(stature_m: float) -> float:
    """Length of one stride (two steps) of the pendulum legs [m]."""
    return 4.0 * leg_length_m(stature_m, 0.0) * math.sin(math.radians(LEG_SWING_DEG))


def leg_length_m(stature_m: float, sole_m: float) -> float:
    """Hip joint to the shoe's axis [m] (the shoe's radius and sole below it)."""
    return HIP_Z * stature_m - SHOE_RADIUS_M + sole_m


def phase_at(distance_walked_m: float, stature_m: float) -> float:
    """Gait phase [rad] after walking ``distance_walked_m``."""
    return 2.0 * math.pi * distance_walked_m / stride_m(stature_m)


def capsules(x: float, y: float, heading_rad: float, stature_m: float, body: Body) -> tuple[np.ndarray, np.ndarray]:
    """World segments (K, 2, 3) and radii (K,) of the body standing at (x, y) facing ``heading_rad``."""
    h, b = stature_m, body.build
    swing = 0.0 if body.phase_rad is None else math.sin(body.phase_rad)
    leg = leg_length_m(h, b.sole_m)
    legs = math.radians(LEG_SWING_DEG) * swing
    # Both legs are at |legs| from vertical: the pelvis drops so the feet reach the ground.
    drop = leg * (1.0 - math.cos(legs))
    lift = b.sole_m - drop  # every body point's z above its barefoot standing height
    forward = np.array([math.cos(heading_rad), math.sin(heading_rad), 0.0])
    left = np.array([-forward[1], forward[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    base = np.array([x, y, 0.0])

    def at(f: float, side: float, z: float) -> np.ndarray:
        return base + f * forward + side * left + z * up

    segments, radii = [], []

    def add(a, b_, r):
        segments.append((a, b_))
        radii.append(r)

    crown = h + lift + b.hair_m
    head_r = HEAD_RADIUS_M + 0.5 * b.hair_m  # hair widens the head a little too
    add(at(0, 0, CHIN_Z * h + lift + head_r), at(0, 0, crown - head_r), head_r)
    add(at(0, 0, SHOULDER_Z * h + lift), at(0, 0, CHIN_Z * h + lift), NECK_RADIUS_M)
    # The torso's rounded end caps keep the shoulders' outline narrower than the chest.
    add(at(0, 0, HIP_Z * h + lift + 0.5 * TORSO_RADIUS_M), at(0, 0, SHOULDER_Z * h + lift - 0.5 * TORSO_RADIUS_M),
        TORSO_RADIUS_M)
    hip_z = HIP_Z * h + lift
    for side, sign in ((HIP_HALF_WIDTH_M, 1.0), (-HIP_HALF_WIDTH_M, -1.0)):
        angle = sign * legs
        ankle = at(leg * math.sin(angle), side, hip_z - leg * math.cos(angle))
        add(at(0, side, hip_z), ankle, LEG_RADIUS_M)
        add(ankle - 0.3 * SHOE_LENGTH_M * forward, ankle + 0.7 * SHOE_LENGTH_M * forward, SHOE_RADIUS_M)
    arm = ARM_LENGTH * h
    shoulder_z = SHOULDER_Z * h + lift - ARM_RADIUS_M
    for side, sign in ((SHOULDER_HALF_WIDTH_M, -1.0), (-SHOULDER_HALF_WIDTH_M, 1.0)):
        angle = sign * math.radians(ARM_SWING_DEG) * swing  # each arm against its side's leg
        add(at(0, side, shoulder_z), at(arm * math.sin(angle), side, shoulder_z - arm * math.cos(angle)),
            ARM_RADIUS_M)
    return np.array(segments, dtype=np.float64), np.array(radii, dtype=np.float64)


def top_m(stature_m: float, body: Body) -> float:
    """Height of the body's highest point above the ground at this instant [m]."""
    segments, radii = capsules(0.0, 0.0, 0.0, stature_m, body)
    return float(np.max(segments[..., 2] + radii[:, None]))


def intersect_capsules(origin: np.ndarray, rays: np.ndarray, segments: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Smallest positive ray parameter t of ``origin + t * rays`` (..., 3) on any capsule; inf: miss."""
    d = rays.astype(np.float64)
    dd = np.einsum("...i,...i->...", d, d)
    best = np.full(d.shape[:-1], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for (a, b), r in zip(segments, radii):
            ba, oa = b - a, origin - a
            baba, baoa, oaoa = ba @ ba, ba @ oa, oa @ oa
            bard, rdoa = d @ ba, d @ oa
            # Side of the (possibly zero-length) segment's cylinder: |(p - a) x ba|^2 = r^2 |ba|^2.
            qa = baba * dd - bard * bard
            qb = baba * rdoa - baoa * bard
            qc = baba * oaoa - baoa * baoa - r * r * baba
            disc = qb * qb - qa * qc
            t_side = (-qb - np.sqrt(disc)) / qa
            along = baoa + t_side * bard
            side = (disc >= 0) & (qa > 1e-12) & (t_side > 0) & (along > 0) & (along < baba)
            t = np.where(side, t_side, np.inf)
            for centre in (a, b):  # spherical end caps
                oc = origin - centre
                hb = d @ oc
                c = oc @ oc - r * r
                disc_cap = hb * hb - dd * c
                t_cap = (-hb - np.sqrt(disc_cap)) / dd
                t = np.where((disc_cap >= 0) & (t_cap > 0) & (t_cap < t), t_cap, t)
            best = np.minimum(best, t)
    return best
