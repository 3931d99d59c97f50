"""Sensor model: illuminance -> photo-electrons -> noisy 8-bit pixels.

A scene value ``rho`` in [0, 255] (texture value, linear in reflected light) collects
``S = rho / 255 * full_well_e * min(1, lux / nominal_lux)`` electrons: at and above the
nominal illuminance auto-exposure keeps the signal at its nominal level; below it the
exposure is at its limit and the signal drops with the light. Shot noise (Poisson,
approximated by a Gaussian of variance S) and read noise (Gaussian, ``read_noise_e``) are
added, then auto-gain ``g = min(nominal_lux / lux, max_gain)`` (>= 1) brightens the image
and the value ``g * (S + noise) * 255 / full_well_e`` is rounded and clipped to uint8.
So SNR = S / sqrt(S + read_noise_e^2): 77 for white at 500 lux, 6 at 5 lux.
Pixel values are linear (no gamma), one noise draw per pixel and channel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class SensorModel:
    """Parameters of the noise and exposure model (module docstring)."""

    nominal_lux: float = 500.0
    full_well_e: float = 6000.0
    read_noise_e: float = 6.0
    max_gain: float = 16.0

    def signal_scale(self, lux: float) -> float:
        """Electrons per scene-value unit at ``lux``."""
        return self.full_well_e / 255.0 * min(1.0, lux / self.nominal_lux)

    def gain(self, lux: float) -> float:
        """Auto-gain applied after read-out (1 in good light, up to ``max_gain``)."""
        return min(max(self.nominal_lux / lux, 1.0), self.max_gain)

    def snr(self, value: float, lux: float) -> float:
        """Predicted signal-to-noise ratio of a pixel of scene value ``value`` at ``lux``."""
        s = value * self.signal_scale(lux)
        return s / math.sqrt(s + self.read_noise_e ** 2)

    def noise_sigma(self, radiance: np.ndarray, lux: float) -> np.ndarray:
        """Return the standard deviation [electrons] of the shot plus read noise of float32 ``radiance`` (H, W, 3)."""
        electrons = cv2.multiply(radiance.reshape(radiance.shape[0], -1), self.signal_scale(lux))
        return cv2.sqrt(cv2.add(electrons, self.read_noise_e ** 2)).reshape(radiance.shape)

    def expose(self, radiance: np.ndarray, lux: float, rng: np.random.Generator,
               background_sigma: np.ndarray | None = None, changed=()) -> np.ndarray:
        """Noisy uint8 image from float32 ``radiance`` (H, W, 3), which is overwritten.

        ``background_sigma``: ``noise_sigma`` of a radiance that equals ``radiance`` outside
        the ``changed`` boxes (u0, v0, u1, v1), e.g. the renderer's static ground (read only):
        then only the boxes' sigma is computed. Gaussian draws come from OpenCV (4x faster
        than numpy here) seeded from ``rng``, so the output is still a deterministic function
        of the generator state.
        """
        if isinstance(lux, bool) or not isinstance(lux, (int, float)) or not math.isfinite(lux) or lux <= 0:
            raise ValueError(f"lux: expected a positive number, got {lux!r}")
        if background_sigma is None:
            background_sigma, changed = self.noise_sigma(radiance, lux), ()
        boxes = [(np.s_[v0:v1, u0:u1], self.noise_sigma(radiance[v0:v1, u0:u1], lux)) for u0, v0, u1, v1 in changed]
        electrons = radiance.reshape(radiance.shape[0], -1)  # 2-D view: OpenCV takes <= 4 channels
        cv2.multiply(electrons, self.signal_scale(lux), dst=electrons)
        noise = np.empty_like(electrons)
        cv2.setRNGSeed(int(rng.integers(2 ** 31)))
        cv2.randn(noise, 0.0, 1.0)
        draws = noise.reshape(radiance.shape)
        boxes = [(box, sigma * draws[box]) for box, sigma in boxes]  # before the draws are scaled
        cv2.multiply(background_sigma.reshape(electrons.shape), noise, dst=noise)
        for box, box_noise in boxes:
            draws[box] = box_noise
        cv2.add(electrons, noise, dst=electrons)
        # Negative readings clip to 0; convertScaleAbs then rounds and saturates at 255.
        cv2.max(electrons, 0.0, dst=electrons)
        pixels = cv2.convertScaleAbs(electrons, alpha=self.gain(lux) * 255.0 / self.full_well_e)
        return pixels.reshape(radiance.shape)
