"""LOMO: Local Maximal Occurrence features (Liao et al., CVPR 2015, section 3).

Follows the authors' reference code (LOMO.m):

* colour: multiscale Retinex with colour restoration (``msrcr``) on the RGB crop, then a
  joint HSV histogram with 8x8x8 bins (V major, H minor as in LOMO.m);
* texture: SILTP with tau = 0.3 and 4 neighbours at distance R in {3, 5} (3^4 = 81 codes)
  on the grey crop (not Retinex-filtered, as in LOMO.m);
* histograms over 10x10 windows with stride 5, maximum over each horizontal row of
  windows (section 3.2), on a 3-level pyramid made by 2x2 average pooling (odd last
  row/column dropped). As in LOMO.m the colour pyramid pools the quantised H, S, V bin
  indices (floor of the mean) and the texture pyramid pools the grey image;
* log(x + 1), then L2 normalisation of the colour part and of each SILTP radius part
  separately (LOMO.m normalises each block with ``normc``), so a descriptor has norm
  sqrt(1 + len(radii)).

Windows are counted without per-window work: because the window size is a multiple of
the stride, a window is a k x k block of stride-sized cells; cell histograms come from one
``np.bincount`` over (image, cell, bin) indices and window histograms from k x k sums.
"""

import cv2
import numpy as np

from bifocal_reid_ros.reid.features import (
    GALLERY_SIZE,
    check_batch,
    check_size,
    setting_float,
    setting_int,
    setting_list,
)

# Colour restoration constants of Jobson, Rahman & Woodell (IEEE TIP 1997), the MSRCR
# the LOMO paper applies (section 3.1).
_CR_ALPHA = 125.0
_CR_BETA = 46.0
_SILTP_POINTS = 4  # 4-neighbour SILTP: 3^4 codes
_CHUNK = 4  # images per pass: cache-sized histogram arrays (fastest measured), bounded memory
_MAX_CV_CHANNELS = 128  # cv2 filters take at most this many channels per call


def msrcr(images: np.ndarray, sigmas, clip) -> np.ndarray:
    """Multiscale Retinex with colour restoration, (N, H, W, 3) uint8 -> float in [0, 1].

    Per channel c (Jobson et al. 1997), with I = pixel + 1 so the log is finite:
        MSR_c = mean_s [log I_c - log(G_s * I_c)]      (Gaussian surround, std s, replicated border)
        C_c   = beta * (log(alpha * I_c) - log(sum_c I_c))   (colour restoration)
        out_c = simplest colour balance of C_c * MSR_c: clip at the clip[0] and clip[1]
                quantiles of the channel and stretch linearly to [0, 1].
    The usual gain/offset of MSRCR is omitted: the colour balance stretch that follows
    cancels any positive affine map. A constant channel maps to 0.
    """
    count, height, width, _ = images.shape
    intensity = images.astype(np.float32) + 1.0
    # Channels last for cv2: (H, W, N*3) planes, filtered in chunks of <= 128 channels.
    planes = intensity.transpose(1, 2, 0, 3).reshape(height, width, count * 3)
    log_planes = np.log(planes)
    msr = np.zeros_like(planes)
    for sigma in sigmas:
        for start in range(0, count * 3, _MAX_CV_CHANNELS):
            chunk = planes[:, :, start:start + _MAX_CV_CHANNELS]
            surround = cv2.GaussianBlur(
                np.ascontiguousarray(chunk), (0, 0), sigma, borderType=cv2.BORDER_REPLICATE
            ).reshape(height, width, -1)
            msr[:, :, start:start + _MAX_CV_CHANNELS] += (
                log_planes[:, :, start:start + _MAX_CV_CHANNELS] - np.log(surround)
            )
    msr = msr.reshape(height, width, count, 3).transpose(2, 0, 1, 3) / len(sigmas)
    restoration = _CR_BETA * (
        np.log(_CR_ALPHA * intensity) - np.log(intensity.sum(axis=3, keepdims=True))
    )
    out = (restoration * msr).astype(np.float64)
    flat = out.reshape(count, height * width, 3)
    low, high = np.quantile(flat, clip, axis=1)  # each (N, 3)
    span = np.maximum(high - low, np.finfo(np.float64).tiny)
    balanced = np.clip((flat - low[:, None]) / span[:, None], 0.0, 1.0)
    return balanced.reshape(count, height, width, 3)


def siltp(grey: np.ndarray, tau: float, radius: int) -> np.ndarray:
    """4-neighbour SILTP codes (Liao et al. 2010) of (N, H, W) grey images, in [0, 81).

    Neighbour n of centre c contributes 1 if n < (1 - tau) c, 2 if n > (1 + tau) c,
    else 0; digits in base 3 in the order right, up, left, down (as in SILTP.m), with
    replicated borders.
    """
    r = radius
    height, width = grey.shape[1:]
    padded = np.pad(grey, ((0, 0), (r, r), (r, r)), mode="edge")
    neighbours = (
        padded[:, r:r + height, 2 * r:2 * r + width],  # right
        padded[:, 0:height, r:r + width],  # up
        padded[:, r:r + height, 0:width],  # left
        padded[:, 2 * r:2 * r + height, r:r + width],  # down
    )
    lower = (1.0 - tau) * grey
    upper = (1.0 + tau) * grey
    codes = np.zeros(grey.shape, dtype=np.int64)
    for digit, neighbour in enumerate(neighbours):
        ternary = (neighbour < lower).astype(np.int64) + 2 * (neighbour > upper)
        codes += ternary * 3**digit
    return codes


def _window_grid(length: int, block: int, step: int) -> int:
    """Return the number of block-sized windows at the given step along one axis."""
    return 0 if length < block else (length - block) // step + 1


def row_max_histograms(patterns: np.ndarray, bins: int, block: int, step: int) -> np.ndarray:
    """(N, H, W) int codes -> (N, rows, bins): per window row, max over its windows' histograms."""
    count, height, width = patterns.shape
    k = block // step
    rows, cols = _window_grid(height, block, step), _window_grid(width, block, step)
    cell_rows, cell_cols = rows + k - 1, cols + k - 1
    cropped = patterns[:, :cell_rows * step, :cell_cols * step]
    cell_row = np.arange(cell_rows * step) // step
    cell_col = np.arange(cell_cols * step) // step
    cell = (cell_row[:, None] * cell_cols + cell_col[None, :])[None]
    image = np.arange(count)[:, None, None]
    index = ((image * cell_rows * cell_cols + cell) * bins + cropped).ravel()
    # A window holds at most block^2 pixels: counts in the smallest type that holds them, so
    # the window sums below move a fraction of int64's memory (they dominate the time).
    counts = np.min_scalar_type(block * block)
    cells = np.bincount(index, minlength=count * cell_rows * cell_cols * bins).astype(counts)
    cells = cells.reshape(count, cell_rows, cell_cols, bins)
    # A window is k x k cells: sum k shifted cell slices along each axis.
    windows = cells[:, :rows].copy()
    for i in range(1, k):
        windows += cells[:, i:i + rows]
    row_windows = windows[:, :, :cols].copy()
    for j in range(1, k):
        row_windows += windows[:, :, j:j + cols]
    return row_windows.max(axis=2).astype(np.int64)


def _pool(images: np.ndarray) -> np.ndarray:
    """2x2 block sums of (N, H, W, ...) arrays, dropping an odd last row/column."""
    count, height, width = images.shape[:3]
    h, w = height // 2, width // 2
    blocks = images[:, :2 * h, :2 * w].reshape(count, h, 2, w, 2, *images.shape[3:])
    return blocks.sum(axis=(2, 4))


def _log_l2(parts) -> np.ndarray:
    """Concatenate per-level histograms, log(x + 1), L2-normalise (LOMO.m normc)."""
    vector = np.log1p(np.concatenate([p.reshape(p.shape[0], -1) for p in parts], axis=1))
    norms = np.linalg.norm(vector, axis=1, keepdims=True)
    return vector / np.maximum(norms, np.finfo(np.float64).tiny)


class LomoExtractor:
    """LOMO descriptor; 26 960-d for 128x48 crops with the defaults."""

    name = "lomo"
    DEFAULTS = {
        "input_size": list(GALLERY_SIZE),
        "num_scales": 3,
        "block_size": 10,
        "block_step": 5,
        "hsv_bins": [8, 8, 8],
        "tau": 0.3,
        "radii": [3, 5],
        "retinex_sigmas": [5.0, 20.0],
        "retinex_clip": [0.01, 0.99],
    }

    def __init__(self, **settings):
        s = {**self.DEFAULTS, **settings}
        self.input_size = check_size(s["input_size"], "input_size")
        self.num_scales = setting_int(s["num_scales"], "num_scales")
        self.block_size = setting_int(s["block_size"], "block_size")
        self.block_step = setting_int(s["block_step"], "block_step")
        if self.block_size % self.block_step:
            raise ValueError(
                f"block_size ({self.block_size}) must be a multiple of block_step "
                f"({self.block_step})"
            )
        self.hsv_bins = [
            setting_int(b, "hsv_bins") for b in setting_list(s["hsv_bins"], 3, "hsv_bins")
        ]
        self.tau = setting_float(s["tau"], "tau")
        self.radii = [setting_int(r, "radii") for r in setting_list(s["radii"], None, "radii")]
        self.retinex_sigmas = [
            setting_float(v, "retinex_sigmas")
            for v in setting_list(s["retinex_sigmas"], None, "retinex_sigmas")
        ]
        clip = [float(v) for v in setting_list(s["retinex_clip"], 2, "retinex_clip")]
        if not 0.0 <= clip[0] < clip[1] <= 1.0:
            raise ValueError(f"retinex_clip must satisfy 0 <= low < high <= 1, got {clip}")
        self.retinex_clip = clip
        self.settings = {
            "input_size": list(self.input_size),
            "num_scales": self.num_scales,
            "block_size": self.block_size,
            "block_step": self.block_step,
            "hsv_bins": self.hsv_bins,
            "tau": self.tau,
            "radii": self.radii,
            "retinex_sigmas": self.retinex_sigmas,
            "retinex_clip": self.retinex_clip,
        }
        self._levels = self._level_shapes()
        colour_rows = sum(rows for _, _, rows in self._levels)
        texture_rows = [
            sum(rows for _, width, rows in self._levels if width >= 2 * r + 1) for r in self.radii
        ]
        self.dim = int(np.prod(self.hsv_bins)) * colour_rows + 3**_SILTP_POINTS * sum(texture_rows)
        if colour_rows == 0 or 0 in texture_rows:
            raise ValueError(
                f"input_size {self.input_size} too small for block_size {self.block_size} "
                f"and radii {self.radii}"
            )

    def _level_shapes(self):
        """(height, width, window rows) of each pyramid level that holds a window."""
        levels = []
        height, width = self.input_size
        for _ in range(self.num_scales):
            rows = _window_grid(height, self.block_size, self.block_step)
            cols = _window_grid(width, self.block_size, self.block_step)
            if rows * cols == 0:  # LOMO.m stops the pyramid here
                break
            levels.append((height, width, rows))
            height, width = height // 2, width // 2
        return levels

    def __call__(self, images: np.ndarray) -> np.ndarray:
        """Return the LOMO descriptors (N, dim) float32 of a batch of (N, H, W, 3) uint8 RGB images."""
        check_batch(images, self.input_size)
        chunks = range(0, len(images), _CHUNK)
        return np.concatenate([self._describe(images[start:start + _CHUNK]) for start in chunks])

    def _describe(self, images: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [self._colour(images)] + self._texture(images), axis=1
        ).astype(np.float32)

    def _colour(self, images: np.ndarray) -> np.ndarray:
        count, height, width, _ = images.shape
        retinex = msrcr(images, self.retinex_sigmas, self.retinex_clip).astype(np.float32)
        hsv = cv2.cvtColor(retinex.reshape(count * height, width, 3), cv2.COLOR_RGB2HSV)
        hsv = hsv.reshape(count, height, width, 3) / np.array([360.0, 1.0, 1.0])
        bins = np.array(self.hsv_bins)
        quantised = np.minimum(np.floor(hsv * bins), bins - 1).astype(np.int64)
        weights = np.array([1, bins[0], bins[0] * bins[1]])  # H minor, V major
        parts = []
        for level, _ in enumerate(self._levels):
            if level:
                quantised = _pool(quantised) // 4  # floor of the mean, as LOMO.m
            patterns = quantised @ weights
            parts.append(
                row_max_histograms(patterns, int(bins.prod()), self.block_size, self.block_step)
            )
        return _log_l2(parts)

    def _texture(self, images: np.ndarray) -> list:
        count, height, width, _ = images.shape
        grey = cv2.cvtColor(images.reshape(count * height, width, 3), cv2.COLOR_RGB2GRAY)
        grey = grey.reshape(count, height, width) / 255.0
        pyramid = [grey]
        for _ in self._levels[1:]:
            pyramid.append(_pool(pyramid[-1]) / 4.0)
        out = []
        for radius in self.radii:
            parts = [
                row_max_histograms(
                    siltp(g, self.tau, radius), 3**_SILTP_POINTS, self.block_size, self.block_step
                )
                for g in pyramid
                if g.shape[2] >= 2 * radius + 1  # LOMO.m skips levels narrower than 2R+1
            ]
            out.append(_log_l2(parts))
        return out
