"""GOG person descriptor.

GOG: Gaussian of Gaussian descriptor (Matsukawa et al., CVPR 2016, "Hierarchical
Gaussian Descriptor for Person Re-Identification").

Per colour space, as the paper describes it:

* pixel features f = [y, M_0, M_90, M_180, M_270, colour channels]: y is the row scaled
  to [0, 1]; M_b is the grey-level gradient magnitude soft-assigned to 4 orientation bins
  centred at 0, 90, 180, 270 degrees (linear in the angle); colour channels scaled to
  [0, 1] (RGB / 255; Lab as L / 100, (a + 128) / 255, (b + 128) / 255; HSV as H / 360,
  S, V; nRnG = (R, G) / (R + G + B), 1/3 for black). d = 8, or 7 for nRnG;
* patch Gaussians over k x k patches (k = 5) at stride 2: mean mu and covariance S
  (maximum-likelihood), S regularised by eps I with eps = eps0 * max(tr S, 0.01)
  (eps0 = 0.001), embedded as the SPD matrix
      P = |S|^(-1/(d+1)) [[S + mu mu^T, mu], [mu^T, 1]]      (det P = 1),
  mapped to the tangent space by the matrix logarithm (log-Euclidean) and
  half-vectorised with off-diagonal entries weighted by sqrt(2): (d+1)(d+2)/2 values;
* region Gaussians: the image is cut into G = 7 horizontal strips of height 2H/(G+1)
  overlapping by half; the patch vectors of the patches lying inside a strip
  are summarised by a Gaussian weighted by exp(-(x - x_c)^2 / (2 sigma^2)) of the patch
  centre column x, with x_c the image centre and sigma = W/4, then embedded, regularised
  and flattened as above: (p+1)(p+2)/2 values for a p-d patch vector.

Details not fixed by the paper are choices of this implementation: the [0, 1] scalings
above, central-difference gradients of the grey image with replicated borders, and a
patch counting for a strip only when it lies wholly inside it.

Region vectors are concatenated (strips top to bottom); colour spaces are concatenated in
the configured order (the paper's fusion uses RGB, Lab, HSV, nRnG). The output is the raw
concatenation: the paper's per-colour-space mean removal and L2 normalisation need
training-set statistics and belong to the metric-learning step.

Patch moments of all colour spaces come from one batched product X^T X per patch, X the
25 pixels' features of every space side by side (the shared y and gradient channels once);
each space's moments are a sub-matrix. The matrix logarithms come from symmetric
eigen-decompositions (one batched call per matrix size at the patch level): the log of
the normalised embedding is V (log l - mean(log l)) V^T, because
det [[S + mu mu^T, mu], [mu^T, 1]] = det S.
"""

import concurrent.futures
import os

import cv2
import numpy as np
import scipy.linalg
from numpy.lib.stride_tricks import sliding_window_view

from bifocal_reid_ros.reid.features import (
    GALLERY_SIZE,
    check_batch,
    check_size,
    setting_float,
    setting_int,
    setting_list,
)

COLOUR_SPACES = ("rgb", "lab", "hsv", "nrng")
_COLOUR_CHANNELS = {"rgb": 3, "lab": 3, "hsv": 3, "nrng": 2}
_SHARED_CHANNELS = 5  # y and 4 gradient orientation bins
_TRACE_FLOOR = 0.01  # eps = eps0 * max(tr S, 0.01), the paper's regulariser
_BATCHED_EIGH_MAX = 16  # matrix size up to which one batched numpy eigh is fastest
_SYEVD = scipy.linalg.lapack.get_lapack_funcs("syevd", dtype=np.float64)
_CHUNK = 4  # images per pass (fastest measured)
_WORKERS = min(2, len(os.sched_getaffinity(0)))  # threads over chunks, on the usable cores


def colour_channels(images: np.ndarray, space: str) -> np.ndarray:
    """(N, H, W, 3) uint8 RGB -> (N, H, W, c) float64 colour channels scaled to [0, 1]."""
    count, height, width, _ = images.shape
    rgb = images / 255.0
    if space == "rgb":
        return rgb
    if space == "nrng":
        total = rgb.sum(axis=3, keepdims=True, dtype=np.float64)
        safe = np.where(total > 0, total, 1.0)
        return np.where(total > 0, rgb[..., :2] / safe, 1.0 / 3.0)
    code, scale, offset = {
        "lab": (cv2.COLOR_RGB2Lab, [100.0, 255.0, 255.0], [0.0, 128.0, 128.0]),
        "hsv": (cv2.COLOR_RGB2HSV, [360.0, 1.0, 1.0], [0.0, 0.0, 0.0]),
    }[space]
    converted = cv2.cvtColor(rgb.astype(np.float32).reshape(count * height, width, 3), code)
    converted = converted.reshape(count, height, width, 3).astype(np.float64)
    return (converted + offset) / scale


def shared_channels(images: np.ndarray) -> np.ndarray:
    """(N, H, W, 3) uint8 RGB -> (N, H, W, 5) float64: y and 4 soft gradient orientation bins."""
    count, height, width, _ = images.shape
    grey = cv2.cvtColor(images.reshape(count * height, width, 3), cv2.COLOR_RGB2GRAY)
    grey = grey.reshape(count, height, width).astype(np.float64) / 255.0
    padded = np.pad(grey, ((0, 0), (1, 1), (1, 1)), mode="edge")
    # Central differences (as MATLAB's gradient) with replicated borders.
    gx = (padded[:, 1:-1, 2:] - padded[:, 1:-1, :-2]) / 2.0
    gy = (padded[:, 2:, 1:-1] - padded[:, :-2, 1:-1]) / 2.0
    magnitude = np.hypot(gx, gy)
    # Orientation in units of the 90-degree bin spacing; linear vote to the two nearest
    # bin centres (0, 90, 180, 270 degrees), wrapping 270 -> 0.
    position = np.mod(np.arctan2(gy, gx) / (np.pi / 2), 4.0)
    lower = np.minimum(np.floor(position), 3.0)
    upper_share = position - lower
    votes = np.stack(
        [
            magnitude * ((lower == b) * (1.0 - upper_share) + (lower == (b - 1) % 4) * upper_share)
            for b in range(4)
        ],
        axis=3,
    )
    rows = np.broadcast_to(
        (np.arange(height, dtype=np.float64) / max(height - 1, 1))[None, :, None, None],
        (count, height, width, 1),
    )
    return np.concatenate([rows, votes], axis=3)


def _eigh(matrices: np.ndarray):
    """Eigen-decomposition of a stack of symmetric matrices (..., n, n)."""
    n = matrices.shape[-1]
    if n <= _BATCHED_EIGH_MAX:  # patch level: many tiny matrices, one batched LAPACK call
        return np.linalg.eigh(matrices)
    # Region level: a few 37x37 to 46x46 matrices per crop. numpy's batched call runs them
    # through multithreaded OpenBLAS, measured 5-20x slower than scipy's per-matrix LAPACK
    # call on a loaded 2-core machine (its threads spin). LAPACK is called directly:
    # scipy.linalg.eigh's checks and workspace query cost ~10 % more.
    values = np.empty(matrices.shape[:-1])
    vectors = np.empty(matrices.shape)
    stacks = (matrices.reshape(-1, n, n), values.reshape(-1, n), vectors.reshape(-1, n, n))
    for m, w, v in zip(*stacks):
        w[:], v[:], info = _SYEVD(m)
        if info:
            raise np.linalg.LinAlgError(f"syevd failed (info {info})")
    return values, vectors


def gaussian_log_vectors(moments: np.ndarray, epsilon0: float) -> np.ndarray:
    """Flatten Gaussians to (..., (d+1)(d+2)/2) log-Euclidean vectors.

    ``moments`` (..., d+1, d+1), C-contiguous, is the second moment E[x x^T] of the
    augmented vector x = [f, 1], i.e. [[S + mu mu^T, mu], [mu^T, 1]]; it is used as scratch
    space (overwritten). S is regularised by eps I (eps = epsilon0 * max(tr S, 0.01)), the
    det-normalised embedding is mapped by the matrix log and half-vectorised (off-diagonal
    entries * sqrt 2).
    """
    d = moments.shape[-1] - 1
    flat_shape = moments.shape[:-2] + ((d + 1) ** 2,)
    # Every (d+2)-th entry of a flattened matrix is on its diagonal: a strided view.
    diagonal = moments.reshape(flat_shape)[..., :: d + 2][..., :d]
    mean = moments[..., d, :d]
    trace = diagonal.sum(axis=-1) - np.einsum("...i,...i->...", mean, mean)
    diagonal += epsilon0 * np.maximum(trace, _TRACE_FLOOR)[..., None]
    values, vectors = _eigh(moments)
    logs = np.log(values)
    logs -= logs.mean(axis=-1, keepdims=True)  # det normalisation |S|^(-1/(d+1))
    # Reusing the input buffer saves allocating (and page-faulting) another large stack.
    scaled = np.multiply(vectors, logs[..., None, :], out=moments)
    log_matrix = scaled @ np.swapaxes(vectors, -1, -2)
    rows, cols = np.triu_indices(d + 1)
    # np.take on the flattened matrices: much faster than indexing two axes with arrays.
    flat = log_matrix.reshape(flat_shape).take(rows * (d + 1) + cols, axis=-1)
    flat *= np.where(rows == cols, 1.0, np.sqrt(2.0))
    return flat


class GogExtractor:
    """GOG descriptor; 27 622-d for 128x48 crops with the defaults (fusion of 4 spaces)."""

    name = "gog"
    DEFAULTS = {
        "input_size": list(GALLERY_SIZE),
        "colour_spaces": list(COLOUR_SPACES),
        "patch_size": 5,
        "patch_step": 2,
        "num_regions": 7,
        "epsilon0": 0.001,
        "weight_sigma_ratio": 0.25,  # column weight sigma = W / 4
    }

    def __init__(self, **settings):
        s = {**self.DEFAULTS, **settings}
        self.input_size = check_size(s["input_size"], "input_size")
        spaces = setting_list(s["colour_spaces"], None, "colour_spaces")
        bad = [c for c in spaces if c not in COLOUR_SPACES]
        if bad or len(set(spaces)) != len(spaces):
            raise ValueError(
                f"colour_spaces must be distinct entries of {list(COLOUR_SPACES)}, got {spaces!r}"
            )
        self.colour_spaces = [str(c) for c in spaces]
        self.patch_size = setting_int(s["patch_size"], "patch_size")
        self.patch_step = setting_int(s["patch_step"], "patch_step")
        self.num_regions = setting_int(s["num_regions"], "num_regions")
        self.epsilon0 = setting_float(s["epsilon0"], "epsilon0")
        self.weight_sigma_ratio = setting_float(s["weight_sigma_ratio"], "weight_sigma_ratio")
        self.settings = {
            "input_size": list(self.input_size),
            "colour_spaces": self.colour_spaces,
            "patch_size": self.patch_size,
            "patch_step": self.patch_step,
            "num_regions": self.num_regions,
            "epsilon0": self.epsilon0,
            "weight_sigma_ratio": self.weight_sigma_ratio,
        }
        height, width = self.input_size
        if self.patch_size > min(height, width):
            raise ValueError(f"patch_size {self.patch_size} exceeds input_size {self.input_size}")
        self._rows = (height - self.patch_size) // self.patch_step + 1
        self._cols = (width - self.patch_size) // self.patch_step + 1
        self._strips = self._strip_patch_rows()
        centres = np.arange(self._cols) * self.patch_step + (self.patch_size - 1) / 2.0
        sigma = self.weight_sigma_ratio * width
        self._column_weights = np.exp(-((centres - (width - 1) / 2.0) ** 2) / (2 * sigma**2))
        self.dim = sum(self.space_dim(c) for c in self.colour_spaces)
        self._groups = self._channel_groups()

    def space_dim(self, space: str) -> int:
        """Output dimension contributed by one colour space: G * (p+1)(p+2)/2."""
        d = _SHARED_CHANNELS + _COLOUR_CHANNELS[space]
        patch = (d + 1) * (d + 2) // 2
        return self.num_regions * (patch + 1) * (patch + 2) // 2

    def _channel_groups(self) -> list:
        """Colour spaces grouped by dimension: (space indices, (S, d+1) feature channels).

        Feature channels are the shared ones, then each colour space's in the configured
        order, then the constant 1 (the augmented coordinate of the patch moment).
        """
        offsets = np.cumsum([_SHARED_CHANNELS] + [_COLOUR_CHANNELS[c] for c in self.colour_spaces])
        ones = offsets[-1]
        groups = {}
        for index in range(len(self.colour_spaces)):
            own = np.arange(offsets[index], offsets[index + 1])
            channels = np.r_[np.arange(_SHARED_CHANNELS), own, ones]
            groups.setdefault(channels.size, []).append((index, channels))
        return [
            ([index for index, _ in members], np.stack([channels for _, channels in members]))
            for members in groups.values()
        ]

    def _strip_patch_rows(self) -> list:
        """Per strip, the slice of patch-grid rows whose patches lie inside it."""
        height = self.input_size[0]
        unit = height / (self.num_regions + 1)
        tops = np.arange(self._rows) * self.patch_step
        strips = []
        for g in range(self.num_regions):
            start, end = round(g * unit), round((g + 2) * unit)
            inside = np.flatnonzero((tops >= start) & (tops + self.patch_size <= end))
            if inside.size == 0:
                raise ValueError(
                    f"input_size {self.input_size} too small for {self.num_regions} regions "
                    f"of {self.patch_size}x{self.patch_size} patches"
                )
            strips.append(slice(inside[0], inside[-1] + 1))
        return strips

    def __call__(self, images: np.ndarray) -> np.ndarray:
        """Return the GOG descriptors (N, dim) float32 of a batch of (N, H, W, 3) uint8 RGB images."""
        check_batch(images, self.input_size)
        chunks = [images[start:start + _CHUNK] for start in range(0, images.shape[0], _CHUNK)]
        workers = min(_WORKERS, len(chunks))
        if workers > 1:
            # numpy's eigh, BLAS and OpenCV release the GIL: chunks run on separate cores.
            with concurrent.futures.ThreadPoolExecutor(workers) as pool:
                parts = list(pool.map(self._describe, chunks))
        else:
            parts = [self._describe(chunk) for chunk in chunks]
        return np.concatenate(parts, axis=0).astype(np.float32)

    def _describe(self, images: np.ndarray) -> np.ndarray:
        count = images.shape[0]
        features = np.concatenate(
            [shared_channels(images)]
            + [colour_channels(images, c) for c in self.colour_spaces]
            + [np.ones(images.shape[:3] + (1,))],
            axis=3,
        )
        moments = self._patch_moments(features)
        described = [None] * len(self.colour_spaces)
        for spaces, channels in self._groups:
            # All colour spaces of one dimension share the batched eigh and region passes.
            size = channels.shape[1]
            pairs = (channels[:, :, None] * moments.shape[1] + channels[:, None, :]).ravel()
            sub = moments.reshape(moments.shape[0], -1).take(pairs, axis=1)
            sub = sub.reshape(-1, len(spaces), size, size)
            patches = gaussian_log_vectors(sub, self.epsilon0)
            patches = patches.reshape(count, self._rows, self._cols, len(spaces), -1)
            regions = self._regions(np.moveaxis(patches, 3, 1))
            for k, space in enumerate(spaces):
                described[space] = regions[:, k]
        return np.concatenate(described, axis=1)

    def _patch_moments(self, features: np.ndarray) -> np.ndarray:
        """(N, H, W, C) features (last one constant 1) -> (N*rows*cols, C, C) patch E[f f^T].

        One small matrix product per patch over all channels of all colour spaces: faster
        than box sums of each product plane (measured), and the shared y and gradient
        channels are multiplied once for every colour space.
        """
        k, step = self.patch_size, self.patch_step
        windows = sliding_window_view(features, (k, k), axis=(1, 2))[:, ::step, ::step]
        # Pixels as rows (N*rows*cols, k*k, C): the faster layout for the product, measured.
        samples = np.moveaxis(windows, 3, 5).reshape(-1, k * k, features.shape[3])
        return (np.swapaxes(samples, 1, 2) @ samples) / (k * k)

    def _regions(self, patches: np.ndarray) -> np.ndarray:
        """(N, S, rows, cols, p) patch vectors of S colour spaces -> (N, S, G * (p+1)(p+2)/2)."""
        count, spaces = patches.shape[:2]
        augmented = np.concatenate([patches, np.ones(patches.shape[:4] + (1,))], axis=4)
        # Square roots of the column weights applied once; each strip's sum is divided out
        # by mulTransposed's scale. Strips are then views: no per-strip copies.
        augmented *= np.sqrt(self._column_weights)[:, None]
        size = augmented.shape[4]
        moments = np.empty((count, spaces, len(self._strips), size, size))
        for g, rows in enumerate(self._strips):  # G = 7 strips of hundreds of patches each
            scale = 1.0 / ((rows.stop - rows.start) * self._column_weights.sum())
            # cv2.mulTransposed: several times faster than numpy matmul/einsum here.
            for n in range(count):
                for c in range(spaces):
                    strip = augmented[n, c, rows].reshape(-1, size)
                    moments[n, c, g] = cv2.mulTransposed(strip, True, scale=scale)
        return gaussian_log_vectors(moments, self.epsilon0).reshape(count, spaces, -1)
