"""Realism switches of the simulator, each independently on or off (all off: the ideal simulator).

* ``calibration``: the estimating side gets a rig that differs from the rendered one by a
  perturbation of the size a chessboard calibration leaves (``CalibrationQuality``):
  per camera, focal lengths and principal point moved so that reprojected points shift by
  ``reprojection_rms_px`` RMS over the image; the fisheye-to-rectilinear rotation and
  translation by ``rotation_deg`` and ``translation_mm`` per axis; the mounting's pitch and
  height (measured on the robot, not by the chessboard) by ``pitch_deg`` and ``height_mm``.
  ``perturb_rig`` returns the drawn errors, which results report.
* ``bodies``: articulated walking people (sim/body.py) with hair and shoe soles drawn per
  person, instead of rigid cylinders.
* ``heights``: statures drawn from N(``mean_m``, ``sigma_m``) per person, replacing the
  listed ones.
* ``light``: the ``REALISTIC_SENSOR``: exposure capped short enough for walking people, so
  auto-exposure runs out below ``nominal_lux`` = 1000 lx and the image gets noisier with
  less light (sim/sensor.py); off: the ideal sensor, which keeps full signal down to 500 lx.

People everywhere in the field of view and partial occlusion are matters of where the
scenario (or experiment) puts people and clutter, not switches.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..rig.camera_model import CameraModel
from ..rig.rig import Mounting, Rig
from .sensor import SensorModel

REALISTIC_SENSOR = SensorModel(nominal_lux=1000.0)
IDEAL_SENSOR = SensorModel()
_GRID = 24  # reprojection RMS over a _GRID x _GRID pixel grid of the image


@dataclass(frozen=True)
class CalibrationQuality:
    """Size of the calibration errors (1 sigma; see the module docstring)."""

    reprojection_rms_px: float = 0.3
    rotation_deg: float = 0.03
    translation_mm: float = 1.0
    pitch_deg: float = 0.3
    height_mm: float = 10.0


@dataclass(frozen=True)
class PopulationHeights:
    """Statures drawn per person from N(mean_m, sigma_m) [m]."""

    mean_m: float = 1.75
    sigma_m: float = 0.07


@dataclass(frozen=True)
class Realism:
    """Which realism switches are on (None / False: off) and their parameters."""

    calibration: CalibrationQuality | None = None
    bodies: bool = False
    heights: PopulationHeights | None = None
    light: bool = False

    @property
    def sensor(self) -> SensorModel:
        """The sensor model the renderer uses."""
        return REALISTIC_SENSOR if self.light else IDEAL_SENSOR

    def describe(self) -> dict:
        """Describe the switches and their parameters, for result files."""
        return {"calibration": dataclasses.asdict(self.calibration) if self.calibration else None,
                "bodies": self.bodies, "heights": dataclasses.asdict(self.heights) if self.heights else None,
                "light": dataclasses.asdict(self.sensor)}


IDEAL = Realism()
REALISTIC = Realism(CalibrationQuality(), True, PopulationHeights(), True)
PRESETS = {"ideal": IDEAL, "realistic": REALISTIC}


def _pixel_grid(cam: CameraModel) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(0, cam.width - 1, _GRID), np.linspace(0, cam.height - 1, _GRID))
    return np.stack([u, v], axis=-1).reshape(-1, 2)


def reprojection_shift(true: CameraModel, estimated: CameraModel) -> np.ndarray:
    """Per image grid point, the pixel shift (N, 2) where ``estimated`` reprojects the point ``true`` sees there."""
    pixels = _pixel_grid(true)
    rays = true.unproject(pixels)
    seen = np.isfinite(rays).all(axis=1) & (rays[:, 2] > 0)
    moved = estimated.project(rays[seen])
    return moved - pixels[seen]


def perturb_camera(cam: CameraModel, rms_px: float, rng: np.random.Generator) -> tuple[CameraModel, dict]:
    """Move fx, fy, cx, cy of ``cam`` in a random direction so reprojected points shift by ``rms_px`` RMS.

    Returns (camera, drawn errors); the RMS is over a grid of the image's pixels.
    """
    direction = rng.normal(size=4)  # relative fx, relative fy, cx [px], cy [px] in units of 1e-3 and 1 px
    scales = np.array([1e-3 * cam.fx, 1e-3 * cam.fy, 1.0, 1.0])

    def moved(k: float) -> CameraModel:
        dfx, dfy, dcx, dcy = k * direction * scales
        return dataclasses.replace(cam, fx=cam.fx + dfx, fy=cam.fy + dfy, cx=cam.cx + dcx, cy=cam.cy + dcy)
    # The shift is linear in K's entries (K maps the distorted normalised point last).
    unit = math.sqrt(np.mean(np.sum(reprojection_shift(cam, moved(1.0)) ** 2, axis=1)))
    out = moved(rms_px / unit if unit > 0 else 0.0)
    errors = {"fx_rel": out.fx / cam.fx - 1.0, "fy_rel": out.fy / cam.fy - 1.0, "cx_px": out.cx - cam.cx,
              "cy_px": out.cy - cam.cy,
              "reprojection_rms_px": float(np.sqrt(np.mean(np.sum(reprojection_shift(cam, out) ** 2, axis=1))))}
    return out, errors


def perturb_rig(rig: Rig, quality: CalibrationQuality, rng: np.random.Generator) -> tuple[Rig, dict]:
    """Draw the rig a calibration of ``quality`` would estimate; (rig, drawn errors)."""
    fisheye, fisheye_errors = perturb_camera(rig.fisheye, quality.reprojection_rms_px, rng)
    rectilinear, rectilinear_errors = perturb_camera(rig.rectilinear, quality.reprojection_rms_px, rng)
    rotation_vector = np.radians(rng.normal(0.0, quality.rotation_deg, 3))
    translation = rng.normal(0.0, quality.translation_mm, 3)
    pitch = float(rng.normal(0.0, quality.pitch_deg))
    height = float(rng.normal(0.0, quality.height_mm))
    delta, _ = cv2.Rodrigues(rotation_vector)
    estimated = Rig(fisheye, rectilinear, delta @ rig.rotation, rig.translation + translation / 1000.0,
                    Mounting(rig.mounting.height_m + height / 1000.0, rig.mounting.pitch_deg + pitch))
    errors = {"fisheye": fisheye_errors, "rectilinear": rectilinear_errors,
              "rotation_deg": float(np.degrees(np.linalg.norm(rotation_vector))),
              "rotation_vector_deg": np.degrees(rotation_vector).tolist(), "translation_mm": translation.tolist(),
              "pitch_deg": pitch, "height_mm": height}
    return estimated, errors
