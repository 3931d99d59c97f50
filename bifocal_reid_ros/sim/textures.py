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


# Fine-detail people (``fine_detail_appearance``): textures 4x the PKU crop, whose identities
# differ mainly in patterns finer than the dewarped fisheye resolves at 6-12 m.
FINE_TEXTURE_SIZE = (512, 192)  # rows, columns
# Pattern periods as pixels of a 128 px tall person (the gallery resolution): a period
# below 2 px is lost (Nyquist), so at 58 px tall (the dewarped fisheye at 12 m) only the
# coarsest survives, at 128 px (the rectilinear at 12 m) all do.
FINE_PERIODS_PX = (2.5, 3.5, 5.0, 7.0)
FINE_PATTERNS = ("horizontal stripes", "vertical stripes", "diagonal stripes", "checks", "dots")
# Few garment base colours, so that many identities share their coarse look (what a
# blurred view keeps: the pattern averages to its base colour).
_SHIRT_PALETTE = ((170, 40, 40), (40, 70, 160), (60, 130, 60), (200, 190, 170), (90, 90, 90), (200, 140, 40))
_TROUSER_PALETTE = ((40, 40, 50), (60, 70, 110), (120, 100, 80), (150, 150, 150))


def _pattern(kind: str, rows: int, cols: int, period: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean pattern in [-1, 1] of ``kind`` with ``period`` texels, random phase."""
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    phase = rng.uniform(0.0, 2.0 * math.pi, 2)
    if kind == "horizontal stripes":
        return np.sign(np.sin(2.0 * math.pi * y / period + phase[0]))
    if kind == "vertical stripes":
        return np.sign(np.sin(2.0 * math.pi * x / period + phase[0]))
    if kind == "diagonal stripes":
        slope = rng.choice([-1.0, 1.0])
        return np.sign(np.sin(2.0 * math.pi * (y + slope * x) / (period * math.sqrt(2.0)) + phase[0]))
    if kind == "checks":
        return np.sign(np.sin(2.0 * math.pi * y / period + phase[0]) * np.sin(2.0 * math.pi * x / period + phase[1]))
    # Dots of a third of the period on a square lattice; rescaled to zero mean.
    dy = np.mod(y + phase[0] * period / (2.0 * math.pi), period) - period / 2
    dx = np.mod(x + phase[1] * period / (2.0 * math.pi), period) - period / 2
    dots = (dx * dx + dy * dy <= (period / 3.0) ** 2).astype(np.float64)
    return (dots - dots.mean()) / max(dots.std(), 1e-9) * 0.5


def fine_detail_appearance(rng: np.random.Generator) -> Appearance:
    """Return a person whose identity lies in fine patterns (see ``FINE_PERIODS_PX``).

    A FINE_TEXTURE_SIZE texture: hair, face, shirt, trousers, shoes as in
    ``procedural_appearance``, with shirt and trousers base colours from small palettes and
    each garment patterned (one of FINE_PATTERNS, a period of FINE_PERIODS_PX, a second colour
    drawn per identity) symmetrically about its base colour, so a view that does not resolve
    the pattern sees the base colour that many identities share. Deterministic for the
    state of ``rng``.
    """
    rows, cols = FINE_TEXTURE_SIZE
    texels_per_px = rows / PERSON_TEXTURE_SIZE[0]
    hair = rng.uniform(15, 90) * np.array([1.0, 0.85, 0.7])
    skin = rng.uniform(0.55, 1.0) * np.array([230.0, 185.0, 150.0])
    shoes = np.full(3, rng.uniform(15, 60))
    image = np.empty((rows, cols, 3))
    y = np.arange(rows) / rows
    top = 0.0
    for bottom, colour, palette in ((0.08, hair, None), (0.14, skin, None), (0.50, None, _SHIRT_PALETTE),
                                    (0.94, None, _TROUSER_PALETTE), (1.01, shoes, None)):
        band = (y >= top) & (y < bottom)
        top = bottom
        if palette is None:
            image[band] = colour
            continue
        base = np.asarray(palette[rng.integers(len(palette))], dtype=np.float64)
        # The pattern's two colours: base +- a contrast of 35-60 grey levels in a random hue.
        direction = rng.normal(size=3)
        swing = rng.uniform(35.0, 60.0) * direction / np.linalg.norm(direction)
        swing = np.minimum(np.abs(swing), np.minimum(base, 255.0 - base)) * np.sign(swing)
        kind = FINE_PATTERNS[rng.integers(len(FINE_PATTERNS))]
        period = FINE_PERIODS_PX[rng.integers(len(FINE_PERIODS_PX))] * texels_per_px
        pattern = _pattern(kind, int(band.sum()), cols, period, rng)
        image[band] = base + pattern[..., None] * swing
    image += 6.0 * _smooth_noise(rng, (rows, cols), 1.5)[..., None]
    return Appearance((np.clip(image, 0, 255).astype(np.uint8),), "fine-detail procedural")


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
