"""Person and ground textures: PKU-layout re-id images or procedural patterns.

PKU layout: ``<dataset>/<person_id>/<camera>_<orientation>.png`` with cameras ``01``/``02``
and orientations 1..8 (RGB person crops, 128 x 48). Camera 01 is kept for the gallery and
camera 02 is rendered, so re-id on simulated frames stays a cross-camera task.
Orientations, read off the images: 7 front, 3 back, 1 facing image-left, 5 facing
image-right, the even ones the diagonals in between.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

GALLERY_CAMERA = "01"
RENDER_CAMERA = "02"
ORIENTATIONS = tuple(range(1, 9))
PERSON_TEXTURE_SIZE = (128, 48)  # rows, columns: the VIPeR / PKU crop size

# Ground: a square tile of paving, repeated; 512 texels over 4 m (7.8 mm per texel).
GROUND_TILE_M = 4.0
GROUND_TEXELS = 512
_PAVING_STONE_M = 0.5
_GROUND_SEED = 20240917  # the ground is part of the fixed set, not of the scenario


def orientation_for(relative_heading_rad: float) -> int:
    """PKU orientation (1..8) showing a person whose heading is ``relative_heading_rad``.

    The angle is the person's heading minus the direction from the person to the camera,
    counter-clockwise seen from above: 0 walks toward the camera (front, 7), +90 deg walks
    to the image right (5), 180 deg away (back, 3), -90 deg to the image left (1).
    """
    step = round((-90.0 - math.degrees(relative_heading_rad)) / 45.0)
    return int(step % 8) + 1


@dataclass(frozen=True, eq=False)
class Appearance:
    """What a person looks like: one RGB image, or eight indexed by PKU orientation."""

    images: tuple
    source: str  # "procedural" or "<dataset>/<person_id>" for reports

    def texture(self, relative_heading_rad: float) -> np.ndarray:
        """RGB uint8 image to wrap on the person seen at ``relative_heading_rad``."""
        if len(self.images) == len(ORIENTATIONS):
            return self.images[orientation_for(relative_heading_rad) - 1]
        return self.images[0]


def _read_rgb(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"{path}: cannot read image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _camera_images(dataset_dir, person_id: str, camera: str) -> list[np.ndarray]:
    person_dir = Path(dataset_dir) / person_id
    paths = [person_dir / f"{camera}_{o}.png" for o in ORIENTATIONS]
    present = [p for p in paths if p.is_file()]
    if not present:
        raise FileNotFoundError(f"{person_dir}: no {camera}_<orientation>.png images")
    return [_read_rgb(p) for p in present]


def dataset_identities(dataset_dir) -> list[str]:
    """Sorted person ids (sub-directory names) of a PKU-layout data set."""
    root = Path(dataset_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: not a directory")
    return sorted(p.name for p in root.iterdir() if p.is_dir())


def gallery_images(dataset_dir, person_id: str) -> list[np.ndarray]:
    """Camera-01 RGB images of ``person_id``, for enrolment (never rendered)."""
    return _camera_images(dataset_dir, person_id, GALLERY_CAMERA)


def dataset_appearance(dataset_dir, person_id: str) -> Appearance:
    """Camera-02 images of ``person_id``; all eight orientations when present, else the first."""
    images = _camera_images(dataset_dir, person_id, RENDER_CAMERA)
    if len(images) != len(ORIENTATIONS):
        images = images[:1]
    return Appearance(tuple(images), f"{Path(dataset_dir).name}/{person_id}")


def _smooth_noise(rng: np.random.Generator, shape, sigma_px: float) -> np.ndarray:
    """Zero-mean unit-std band-limited noise, periodic in both axes (FFT low-pass)."""
    white = rng.standard_normal(shape)
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.fftfreq(shape[1])[None, :]
    gain = np.exp(-2.0 * (math.pi * sigma_px) ** 2 * (fx * fx + fy * fy))
    noise = np.real(np.fft.ifft2(np.fft.fft2(white) * gain))
    return noise / noise.std()


def procedural_appearance(rng: np.random.Generator, shirt_rgb=None, trousers_rgb=None) -> Appearance:
    """Clothing from ``rng``: hair, face, shirt (striped or plain), trousers, shoes.

    ``shirt_rgb`` / ``trousers_rgb`` fix those colours (e.g. for look-alike people; a given
    shirt is plain); skin, hair and fabric grain still come from ``rng``. The fine fabric
    noise gives the stereo matcher something to lock on to.
    """
    rows, cols = PERSON_TEXTURE_SIZE
    shirt = np.asarray(shirt_rgb if shirt_rgb is not None else rng.uniform(30, 230, 3), dtype=np.float64)
    trousers = np.asarray(trousers_rgb if trousers_rgb is not None else rng.uniform(20, 160, 3),
                          dtype=np.float64)
    hair = rng.uniform(15, 90) * np.array([1.0, 0.85, 0.7])
    skin = rng.uniform(0.55, 1.0) * np.array([230.0, 185.0, 150.0])
    shoes = np.full(3, rng.uniform(15, 60))
    y = np.arange(rows)[:, None] / rows
    # Band boundaries as fractions of the height: hair | face | shirt | trousers | shoes.
    bands = [(0.08, hair), (0.14, skin), (0.50, shirt), (0.94, trousers), (1.01, shoes)]
    image = np.empty((rows, cols, 3))
    top = 0.0
    for bottom, colour in bands:
        image[((y >= top) & (y < bottom))[:, 0]] = colour
        top = bottom
    if shirt_rgb is None and rng.random() < 0.5:
        period = rng.integers(5, 12)
        stripe = rng.uniform(20, 235, 3)
        in_shirt = ((y >= 0.14) & (y < 0.50))[:, 0]
        striped = in_shirt & ((np.arange(rows) // (period / 2)) % 2 == 1)
        image[striped] = stripe
    image += 10.0 * _smooth_noise(rng, (rows, cols), 0.8)[..., None]
    return Appearance((np.clip(image, 0, 255).astype(np.uint8),), "procedural")


def ground_texture() -> np.ndarray:
    """Periodic RGB float32 paving tile (GROUND_TEXELS square over GROUND_TILE_M)."""
    rng = np.random.default_rng(_GROUND_SEED)
    n = GROUND_TEXELS
    stone = int(round(n * _PAVING_STONE_M / GROUND_TILE_M))
    stones = n // stone
    tint = rng.uniform(0.8, 1.2, (stones, stones, 1)) * np.array([150.0, 140.0, 125.0])
    idx = np.arange(n) // stone
    image = tint[idx[:, None], idx[None, :]]
    grout = (np.arange(n) % stone) < 2
    image[grout[:, None] | grout[None, :]] *= 0.45
    # Two scales of periodic grain: fine for stereo texture, coarse for stains.
    grain = 14.0 * _smooth_noise(rng, (n, n), 0.7) + 10.0 * _smooth_noise(rng, (n, n), 8.0)
    return np.clip(image + grain[..., None], 0, 255).astype(np.float32)
