"""Closed-form working-distance and stereo precision model (DESIGN.md section 3).

All functions accept scalars or numpy arrays and broadcast. Units: metres for depths,
heights and baselines; pixels for focal lengths after rectification, image offsets and
matching errors; millimetres and micrometres where the name says so.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import erf


def _positive(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
    return arr


def _non_negative(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or not np.all(arr >= 0):
        raise ValueError(f"{name}: must be finite and >= 0, got {value!r}")
    return arr


def focal_length_px(focal_mm, pixel_pitch_um):
    """Focal length in pixels: f / p."""
    return _positive("focal_mm", focal_mm) * 1e3 / _positive("pixel_pitch_um", pixel_pitch_um)


def horizontal_fov_deg(focal_mm, sensor_width_px, pixel_pitch_um):
    """Horizontal opening angle of a pinhole lens: 2 atan(w p / (2 f)) [deg]."""
    half_width_mm = _positive("sensor_width_px", sensor_width_px) * _positive(
        "pixel_pitch_um", pixel_pitch_um) * 1e-3 / 2.0
    return np.degrees(2.0 * np.arctan(half_width_mm / _positive("focal_mm", focal_mm)))


def working_distance(focal_mm, pixel_pitch_um, person_height_m=1.75, gallery_height_px=128):
    """Depth at which a person of height h_pW images to h_pI pixels: Z = f h_pW / (h_pI p)."""
    return (focal_length_px(focal_mm, pixel_pitch_um) * _positive("person_height_m", person_height_m)
            / _positive("gallery_height_px", gallery_height_px))


def depth_sigma(depth, focal_px, baseline, sigma_m):
    """Eq. (1): sigma_Z = Z^2 / (f B) * sigma_m."""
    z = _positive("depth", depth)
    return z * z / (_positive("focal_px", focal_px) * _positive("baseline", baseline)) * _non_negative(
        "sigma_m", sigma_m)


def lateral_sigma(offset_px, depth, focal_px, sigma_z, sigma_px=1.0):
    """Eqs. (2)/(3): sigma_X = sqrt(((x - ppx)/f sigma_Z)^2 + (Z/f sigma_x)^2); same for Y.

    ``offset_px`` is x - ppx (for sigma_X) or y - ppy (for sigma_Y).
    """
    f = _positive("focal_px", focal_px)
    offset = np.asarray(offset_px, dtype=np.float64)
    return np.hypot(offset / f * _non_negative("sigma_z", sigma_z),
                    _positive("depth", depth) / f * _non_negative("sigma_px", sigma_px))


def point_sigmas(x, y, depth, focal_px, baseline, sigma_m, ppx, ppy, sigma_x=1.0, sigma_y=1.0):
    """Eqs. (1)-(3) for an image point (x, y) at depth Z: returns (sigma_X, sigma_Y, sigma_Z)."""
    sz = depth_sigma(depth, focal_px, baseline, sigma_m)
    return (lateral_sigma(np.asarray(x) - ppx, depth, focal_px, sz, sigma_x),
            lateral_sigma(np.asarray(y) - ppy, depth, focal_px, sz, sigma_y), sz)


def point_covariance(x, y, depth, focal_px, baseline, sigma_m, ppx, ppy, sigma_x=1.0, sigma_y=1.0) -> np.ndarray:
    """Return the 3x3 covariance of a stereo point.

    3x3 covariance of the stereo point of image point (x, y) at depth Z = f B / d (one focal
    length for both axes, as after rectification): J diag(sigma_m^2, sigma_x^2, sigma_y^2) J^T with
    J the Jacobian of (X, Y, Z) by (d, x, y). Its diagonal is eqs. (1)-(3) squared; the
    off-diagonal terms say that X, Y and Z err together along the viewing ray.
    """
    f, z = _positive("focal_px", focal_px), _positive("depth", depth)
    dz_dd = -z * z / (f * _positive("baseline", baseline))  # dZ/dd = -Z / d
    jacobian = np.array([[(x - ppx) / f * dz_dd, z / f, 0.0],
                         [(y - ppy) / f * dz_dd, 0.0, z / f],
                         [dz_dd, 0.0, 0.0]])
    noise = np.diag([_non_negative("sigma_m", sigma_m) ** 2, _non_negative("sigma_x", sigma_x) ** 2,
                     _non_negative("sigma_y", sigma_y) ** 2])
    return jacobian @ noise @ jacobian.T


def parallax_sigma_for_depth_step(depth, focal_px, baseline, depth_step):
    """Eq. (1) solved for sigma_m: matching precision [px] that resolves ``depth_step`` at Z."""
    z = _positive("depth", depth)
    return _positive("depth_step", depth_step) * _positive("focal_px", focal_px) * _positive(
        "baseline", baseline) / (z * z)


def height_sigma(pitch_deg, sigma_z, sigma_y):
    """Eq. (4): sigma_height = sqrt((sin(beta) sigma_Z)^2 + (cos(beta) sigma_Y)^2)."""
    beta = np.radians(np.asarray(pitch_deg, dtype=np.float64))
    return np.hypot(np.sin(beta) * _non_negative("sigma_z", sigma_z),
                    np.cos(beta) * _non_negative("sigma_y", sigma_y))


def height_sigma_cases(depth, focal_px, baseline, sigma_m, pitch_deg, image_height,
                       ppy=None, sigma_y=1.0):
    """Eq. (4) best and worst case: head point at the principal point / at the image border.

    The border is the image row farthest from ppy (default ppy: image centre).
    Returns (best, worst) in metres.
    """
    h = _positive("image_height", image_height)
    ppy = h / 2.0 if ppy is None else np.asarray(ppy, dtype=np.float64)
    sz = depth_sigma(depth, focal_px, baseline, sigma_m)
    border = np.maximum(ppy, h - ppy)
    best = height_sigma(pitch_deg, sz, lateral_sigma(0.0, depth, focal_px, sz, sigma_y))
    worst = height_sigma(pitch_deg, sz, lateral_sigma(border, depth, focal_px, sz, sigma_y))
    return best, worst


def rejection_interval(height, e):
    """Eq. (5): gallery heights outside [h - 2e, h + 2e] are rejected; returns (low, high)."""
    h = np.asarray(height, dtype=np.float64)
    e = _non_negative("e", e)
    return h - 2.0 * e, h + 2.0 * e


def keep_candidates(gallery_heights, measured_height, e):
    """Eq. (5) as a mask: True where a gallery height lies inside [h - 2e, h + 2e]."""
    low, high = rejection_interval(measured_height, e)
    g = np.asarray(gallery_heights, dtype=np.float64)
    return (g >= low) & (g <= high)


def indistinguishable_fraction(height, e, mu_p=1.75, sigma_p=0.07):
    """Eq. (6): fraction p of a N(mu_P, sigma_P) population inside [h - 2e, h + 2e]."""
    low, high = rejection_interval(height, e)
    scale = np.sqrt(2.0) * _positive("sigma_p", sigma_p)
    return 0.5 * erf((high - mu_p) / scale) - 0.5 * erf((low - mu_p) / scale)


def worst_case_rank(gallery_size, fraction):
    """rank_WC = s * p: candidates left after rejection in a gallery of s people."""
    return _positive("gallery_size", gallery_size) * _non_negative("fraction", fraction)


def worst_case_ranks(heights, e, gallery_size, mu_p=1.75, sigma_p=0.07) -> np.ndarray:
    """Integer worst-case rank ``ceil(s · p)`` of each person, p from eq. (6) at its height.

    The gate is centred on the true height (no measurement noise); the rank is at least 1 (the
    person itself is always a candidate).
    """
    if isinstance(gallery_size, bool) or int(gallery_size) != gallery_size or gallery_size < 1:
        raise ValueError(f"gallery_size: must be an integer >= 1, got {gallery_size!r}")
    rank = worst_case_rank(int(gallery_size), indistinguishable_fraction(heights, e, mu_p, sigma_p))
    # The tolerance keeps s · p = 3.0000000001 (rounding of erf) from counting as rank 4.
    return np.maximum(1, np.ceil(rank - 1e-9)).astype(np.int64)


def worst_case_rank_cmc(e, gallery_size=316, mu_p=1.75, sigma_p=0.07, seed=0):
    """Worst-case ranks of a drawn N(mu_P, sigma_P) population and their CMC (Fig. 13 protocol).

    ``gallery_size`` heights are drawn; gallery and probe set are the same people. Returns
    ``(ranks, cmc)``: ``cmc[r - 1]`` is the fraction of people with rank <= r, r = 1 .. s.
    """
    heights = np.random.default_rng(seed).normal(mu_p, float(_positive("sigma_p", sigma_p)), int(gallery_size))
    ranks = worst_case_ranks(heights, e, gallery_size, mu_p, sigma_p)
    return ranks, cmc_of_ranks(ranks, int(gallery_size))


def cmc_of_ranks(ranks, length: int) -> np.ndarray:
    """CMC of 1-based ranks: entry r - 1 is the fraction of ranks <= r, r = 1 .. ``length``."""
    ranks = np.asarray(ranks, dtype=np.int64)
    if ranks.size == 0 or ranks.min() < 1 or ranks.max() > length:
        raise ValueError(f"ranks: need 1 .. {length}, got {ranks.min() if ranks.size else 'none'} .. "
                         f"{ranks.max() if ranks.size else 'none'}")
    return np.cumsum(np.bincount(ranks, minlength=length + 1))[1:] / ranks.size


def first_full_rank(cmc) -> int:
    """First rank (1-based) at which a CMC curve reaches 100 %."""
    cmc = np.asarray(cmc, dtype=np.float64)
    if cmc.size == 0 or cmc[-1] < 1.0:
        raise ValueError("cmc: never reaches 100 %")
    return int(np.argmax(cmc >= 1.0)) + 1


@dataclass(frozen=True)
class RejectionCMC:
    """Result of :func:`simulate_rejection_cmc`.

    ``cmc[r - 1]`` is the fraction of trials needing at most r ranks; ``kept`` the number of
    candidates kept per trial; ``true_kept`` whether the true person survived the gate.
    """

    cmc: np.ndarray
    kept: np.ndarray
    true_kept: np.ndarray

    @property
    def rank_100(self) -> int:
        """First rank at which the CMC reaches 100 %."""
        return first_full_rank(self.cmc)

    @property
    def rejected_fraction(self) -> float:
        """Mean fraction of the gallery rejected by the height gate."""
        return float(1.0 - self.kept.mean() / self.cmc.size)


def simulate_rejection_cmc(e, gallery_size=316, mu_p=1.75, sigma_p=0.07, trials=2000, seed=0):
    """Candidate-rejection CMC by simulation (eq. 5 over a N(mu_P, sigma_P) population).

    Each trial draws a gallery of ``gallery_size`` heights from the population; the first is
    the true person, whose height is measured with Gaussian error of standard deviation e.
    The gate (5) keeps the gallery people within [h - 2e, h + 2e] of the measurement. Height
    cannot order the kept candidates, so in the worst case the true match is the last of
    them: the ranks that must be kept to be sure of it are the number kept, k.
    CMC(r) = fraction of trials with k <= r, for r = 1 .. gallery_size.
    The 2e gate itself misses the true person in about 4.6 % of trials (|error| > 2 sigma);
    ``true_kept`` records that separately rather than folding it into the rank.
    """
    e = float(_non_negative("e", e))
    if isinstance(gallery_size, bool) or int(gallery_size) != gallery_size or gallery_size < 1:
        raise ValueError(f"gallery_size: must be an integer >= 1, got {gallery_size!r}")
    if isinstance(trials, bool) or int(trials) != trials or trials < 1:
        raise ValueError(f"trials: must be an integer >= 1, got {trials!r}")
    sigma_p = float(_positive("sigma_p", sigma_p))
    s = int(gallery_size)
    rng = np.random.default_rng(seed)
    gallery = rng.normal(mu_p, sigma_p, size=(int(trials), s))
    measured = gallery[:, 0] + rng.normal(0.0, e, size=int(trials))
    kept_mask = keep_candidates(gallery, measured[:, None], e)
    kept = kept_mask.sum(axis=1)
    # cumsum[r] counts trials with k <= r; k = 0 (everyone rejected) needs rank 1 at most.
    cmc = np.cumsum(np.bincount(kept, minlength=s + 1))[1:] / kept.size
    return RejectionCMC(cmc=cmc, kept=kept, true_kept=kept_mask[:, 0])
