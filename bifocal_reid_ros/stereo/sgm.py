"""Semi-global stereo matching with the stereo_image_proc parameter set.

Disparity convention (stereo_image_proc / stereo_msgs DisparityImage): float32 pixels,
``d = x_left - x_right`` on the rectified pair, invalid pixels ``min_disparity - 1``.

The matcher is OpenCV's StereoSGBM (or StereoBM) plus steps that OpenCV leaves out and that
matter for accuracy (Middlebury Tsukuba bad-1 over all ground-truth pixels: plain SGBM
12 %, this pipeline with the defaults below < 4 %):

* ``match_left_border``: OpenCV leaves the left ``min_disparity + disparity_range`` columns
  invalid because part of their search range lies outside the right image. Padding both
  images with replicated columns lets those pixels match inside the image (their true match
  usually is) while the padded candidates simply score badly.
* ``left_right_check``: a second matcher with the right image as reference
  (``cv2.ximgproc.createRightMatcher``); a left disparity is rejected where the right view
  disagrees by more than ``disp12_max_diff``. This catches the occluded pixels left of
  foreground objects that SGBM's built-in check (derived from the left cost volume) keeps.
* ``fill_holes``: Hirschmueller's occlusion filling: an invalid pixel takes the smaller
  (farther, background) of the nearest valid disparities left and right on its row.
* ``median_radius``: a median of the disparities weighted by similarity in the left image
  (``cv2.ximgproc.weightedMedianFilter``) that snaps disparity edges to image edges.
* ``wls_filter``: alternatively, OpenCV's edge-aware WLS disparity filter (fills and
  smooths; better bad-2, worse bad-1 on Tsukuba).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import cv2
import numpy as np

BLOCK_MATCHING = 0
SEMI_GLOBAL_BLOCK_MATCHING = 1

SGBM_MODES = {
    0: cv2.STEREO_SGBM_MODE_SGBM,
    1: cv2.STEREO_SGBM_MODE_HH,
    2: cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    3: cv2.STEREO_SGBM_MODE_HH4,
}
SGBM_MODE_NAMES = {"sgbm": 0, "hh": 1, "sgbm_3way": 2, "hh4": 3}

# OpenCV returns fixed-point disparities with 4 fractional bits.
_DISP_SCALE = 16.0
# Weighted median: weights exp(-|I_p - I_q|^2 / sigma^2)-like (WMF_IV2) with a narrow sigma in
# grey levels, so that pixels across an intensity edge barely vote.
_WMF_SIGMA = 5.0
_WMF_WEIGHT = cv2.ximgproc.WMF_IV2


class ParameterRange(NamedTuple):
    """Range of one parameter as a ROS parameter descriptor wants it (None for booleans)."""

    minimum: float | int | None
    maximum: float | int | None
    step: float | int | None
    description: str


PARAMETER_RANGES: dict[str, ParameterRange] = {
    "stereo_algorithm": ParameterRange(
        0, 1, 1, "Stereo algorithm: Block Matching (0) or Semi-Global Block Matching (1)"),
    "sgbm_mode": ParameterRange(
        0, 3, 1, "SGBM variant: 0 SGBM (5 paths), 1 HH (8 paths), 2 SGBM_3WAY, 3 HH4 (4 paths)"),
    "min_disparity": ParameterRange(-2048, 2048, 1, "Disparity to begin search at in pixels"),
    "disparity_range": ParameterRange(
        32, 4096, 16, "Number of disparities to search in pixels (must be a multiple of 16)"),
    # stereo_image_proc allows 5..255; SGBM also works with 1 and 3 (block matching needs >= 5).
    "correlation_window_size": ParameterRange(
        1, 255, 2, "SAD correlation window width in pixels (must be odd; >= 5 for block matching)"),
    "prefilter_size": ParameterRange(
        5, 255, 2, "Normalization window size in pixels (must be odd; block matching only)"),
    "prefilter_cap": ParameterRange(1, 63, 1, "Bound on normalized pixel values"),
    "texture_threshold": ParameterRange(
        0, 10000, 1, "Filter out if SAD window response does not exceed texture threshold (block matching only)"),
    "uniqueness_ratio": ParameterRange(
        0.0, 100.0, 0.0, "Filter out if best match does not sufficiently exceed the next-best match"),
    "speckle_size": ParameterRange(0, 1000, 1, "Reject regions smaller than this size in pixels"),
    "speckle_range": ParameterRange(0, 31, 1, "Maximum allowed difference between detected disparities"),
    "disp12_max_diff": ParameterRange(
        -1, 128, 1, "Maximum allowed difference in the left-right disparity check in pixels (negative: no check)"),
    "P1": ParameterRange(
        0.0, 4000.0, 0.0, "Penalty for disparity changes of 1 between neighbours (Semi-Global Block Matching only)"),
    "P2": ParameterRange(
        0.0, 4000.0, 0.0, "Penalty for larger disparity changes, > P1 (Semi-Global Block Matching only)"),
    "left_right_check": ParameterRange(
        None, None, None, "Reject disparities the right-reference matcher disagrees with"),
    "fill_holes": ParameterRange(
        None, None, None, "Fill invalid pixels from the farther valid neighbour on the same row"),
    "median_radius": ParameterRange(0, 15, 1, "Radius of the image-guided weighted median filter in pixels (0: off)"),
    "subpixel": ParameterRange(None, None, None, "Keep sub-pixel disparities (off: round to whole pixels)"),
    "wls_filter": ParameterRange(
        None, None, None, "Use OpenCV's WLS disparity filter instead of hole filling and median"),
    "wls_lambda": ParameterRange(0.0, 100000.0, 0.0, "WLS filter smoothness weight"),
    "wls_sigma": ParameterRange(0.1, 10.0, 0.0, "WLS filter sensitivity to image edges"),
    "match_left_border": ParameterRange(
        None, None, None, "Match the left border whose search range leaves the image (OpenCV leaves it invalid)"),
    "roi_margin": ParameterRange(0, 256, 1, "Context in pixels matched around each region of interest"),
}


@dataclass(frozen=True)
class SgmParameters:
    """Matcher settings; names and meaning follow stereo_image_proc's disparity node.

    P1/P2 default to the usual 8*w^2 and 32*w^2 for one grey channel and w = 3.
    ``disparity_range`` 128 covers the reference rig (f 853 px, B 0.21 m) down to 1.4 m.
    """

    stereo_algorithm: int = SEMI_GLOBAL_BLOCK_MATCHING
    sgbm_mode: int = 3
    min_disparity: int = 0
    disparity_range: int = 128
    correlation_window_size: int = 3
    prefilter_size: int = 9
    prefilter_cap: int = 31
    texture_threshold: int = 10
    uniqueness_ratio: float = 10.0
    speckle_size: int = 100
    speckle_range: int = 2
    disp12_max_diff: int = 1
    P1: float = 72.0
    P2: float = 288.0
    left_right_check: bool = True
    fill_holes: bool = True
    median_radius: int = 5
    subpixel: bool = True
    wls_filter: bool = False
    wls_lambda: float = 8000.0
    wls_sigma: float = 1.5
    match_left_border: bool = True
    roi_margin: int = 32

    def validate(self) -> None:
        """Raise ValueError with the reason when the settings are unusable."""
        reason = validation_error(self)
        if reason is not None:
            raise ValueError(reason)

    def replace(self, **changes) -> "SgmParameters":
        """Return a validated copy with some fields changed."""
        unknown = sorted(set(changes) - set(PARAMETER_RANGES))
        if unknown:
            raise ValueError(f"unknown SGM parameter(s): {', '.join(unknown)}")
        params = dataclasses.replace(self, **changes)
        params.validate()
        return params


def _type_error(name: str, value, default) -> str | None:
    if isinstance(default, bool):
        return None if isinstance(value, (bool, np.bool_)) else f"{name} {value!r} must be a boolean"
    if isinstance(value, (bool, np.bool_)):
        return f"{name} {value!r} must be a number, not a boolean"
    if isinstance(default, int):
        return None if isinstance(value, (int, np.integer)) else f"{name} {value!r} must be an integer"
    if not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(value):
        return f"{name} {value!r} must be a finite number"
    return None


def validation_error(params: SgmParameters) -> str | None:
    """Why ``params`` cannot be used (one human sentence), or None when they are fine."""
    defaults = SgmParameters()
    for name, rng in PARAMETER_RANGES.items():
        value = getattr(params, name)
        reason = _type_error(name, value, getattr(defaults, name))
        if reason:
            return reason
        if rng.minimum is not None and not rng.minimum <= value <= rng.maximum:
            return f"{name} {value} is outside [{rng.minimum}, {rng.maximum}]"
    if params.disparity_range % 16:
        return f"disparity_range {params.disparity_range} is not a multiple of 16"
    if params.correlation_window_size % 2 == 0:
        return f"correlation_window_size {params.correlation_window_size} must be odd"
    if params.stereo_algorithm == BLOCK_MATCHING:
        if params.correlation_window_size < 5:
            return (f"correlation_window_size {params.correlation_window_size} must be >= 5 "
                    "for block matching")
        if params.prefilter_size % 2 == 0:
            return f"prefilter_size {params.prefilter_size} must be odd"
    elif params.P2 <= params.P1:
        return f"P2 {params.P2:g} must be greater than P1 {params.P1:g}"
    return None


def create_opencv_matcher(params: SgmParameters) -> cv2.StereoMatcher:
    """Return the bare OpenCV matcher for ``params`` (validated), without any of the extra steps."""
    params.validate()
    if params.stereo_algorithm == BLOCK_MATCHING:
        m = cv2.StereoBM.create(params.disparity_range, params.correlation_window_size)
        m.setMinDisparity(params.min_disparity)
        m.setPreFilterSize(params.prefilter_size)
        m.setPreFilterCap(params.prefilter_cap)
        m.setTextureThreshold(params.texture_threshold)
        m.setUniquenessRatio(int(round(params.uniqueness_ratio)))
        m.setSpeckleWindowSize(params.speckle_size)
        m.setSpeckleRange(params.speckle_range)
        m.setDisp12MaxDiff(params.disp12_max_diff)
        return m
    return cv2.StereoSGBM.create(
        minDisparity=params.min_disparity,
        numDisparities=params.disparity_range,
        blockSize=params.correlation_window_size,
        P1=int(round(params.P1)),
        P2=int(round(params.P2)),
        disp12MaxDiff=params.disp12_max_diff,
        preFilterCap=params.prefilter_cap,
        uniquenessRatio=int(round(params.uniqueness_ratio)),
        speckleWindowSize=params.speckle_size,
        speckleRange=params.speckle_range,
        mode=SGBM_MODES[params.sgbm_mode],
    )


def _as_grey(name: str, image) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"{name}: expected uint8 pixels, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)  # 3-channel input is taken as RGB
    if image.ndim == 2:
        return np.ascontiguousarray(image)
    raise ValueError(f"{name}: expected an HxW or HxWx3 image, got shape {image.shape}")


def fill_from_background(disparity: np.ndarray, invalid: np.ndarray) -> np.ndarray:
    """Fill invalid pixels from the background along their row.

    Fill ``invalid`` pixels with the smaller of the nearest valid values left and right on
    their row (occlusions belong to the background); rows without valid pixels stay as given.
    """
    h, w = disparity.shape
    cols = np.arange(w)
    rows = np.arange(h)[:, None]
    left_idx = np.maximum.accumulate(np.where(invalid, -1, cols), axis=1)
    right_idx = np.minimum.accumulate(np.where(invalid, w, cols)[:, ::-1], axis=1)[:, ::-1]
    from_left = np.where(left_idx >= 0, disparity[rows, np.clip(left_idx, 0, w - 1)], np.inf)
    from_right = np.where(right_idx < w, disparity[rows, np.clip(right_idx, 0, w - 1)], np.inf)
    fill = np.minimum(from_left, from_right)
    return np.where(invalid & np.isfinite(fill), fill, disparity).astype(np.float32)


def _merge_rectangles(rects: list[list[int]]) -> list[list[int]]:
    """Replace overlapping rectangles (x0, y0, x1, y1) by their bounding boxes until none overlap."""
    merged = True
    while merged:
        merged = False
        for i in range(len(rects)):
            for j in range(i + 1, len(rects)):
                a, b = rects[i], rects[j]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    rects[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                    del rects[j]
                    merged = True
                    break
            if merged:
                break
    return rects


class SgmMatcher:
    """Disparity from a rectified pair; the OpenCV matchers are built once per parameter set."""

    def __init__(self, params: SgmParameters | None = None):
        self.params = params if params is not None else SgmParameters()
        self._left = create_opencv_matcher(self.params)
        needs_right = self.params.left_right_check or self.params.wls_filter
        self._right = cv2.ximgproc.createRightMatcher(self._left) if needs_right else None
        self._wls = None
        if self.params.wls_filter:
            self._wls = cv2.ximgproc.createDisparityWLSFilter(self._left)
            self._wls.setLambda(self.params.wls_lambda)
            self._wls.setSigmaColor(self.params.wls_sigma)

    @property
    def invalid_value(self) -> float:
        """Return the value that marks invalid disparities: ``min_disparity - 1``."""
        return float(self.params.min_disparity - 1)

    def _padding(self) -> tuple[int, int]:
        p = self.params
        if not p.match_left_border:
            return 0, 0
        return max(0, p.min_disparity + p.disparity_range), max(0, -p.min_disparity)

    def valid_window(self, width: int, height: int) -> tuple[int, int, int, int]:
        """Return the window of potentially valid disparities, as stereo_image_proc computes it.

        (x, y, w, h) of the potentially valid disparities, as stereo_image_proc computes it
        (its right edge and off-by-one included); the left search border only when it is
        not matched (``match_left_border`` off).
        """
        p = self.params
        border = p.correlation_window_size // 2
        if p.match_left_border:
            left, right_margin = border, border
        else:
            left = p.disparity_range + p.min_disparity + border - 1
            right_margin = border + p.min_disparity if p.min_disparity >= 0 else max(border, -p.min_disparity)
        right = width - 1 - right_margin
        top, bottom = border, height - 1 - border
        return left, top, max(0, right - left), max(0, bottom - top)

    def compute(self, left, right) -> np.ndarray:
        """Disparity of the left image in pixels (float32), invalid = ``min_disparity - 1``."""
        left_g, right_g = _as_grey("left", left), _as_grey("right", right)
        if left_g.shape != right_g.shape:
            raise ValueError(f"right: shape {right_g.shape} differs from left {left_g.shape}")
        return self._compute_grey(left_g, right_g)

    def _compute_grey(self, left: np.ndarray, right: np.ndarray,
                      median_regions: Sequence[Sequence[int]] | None = None) -> np.ndarray:
        """Disparity of a grey pair; the weighted median runs only in ``median_regions`` when given."""
        p = self.params
        pad_l, pad_r = self._padding()
        # The right matcher searches to the right of each right-image pixel; past the image
        # edge OpenCV returns garbage there (not invalid), which would fail good left pixels.
        extra = max(0, p.min_disparity + p.disparity_range) if self._right is not None else 0
        if pad_l or pad_r or extra:
            left_p = cv2.copyMakeBorder(left, 0, 0, pad_l, pad_r + extra, cv2.BORDER_REPLICATE)
            right_p = cv2.copyMakeBorder(right, 0, 0, pad_l, pad_r + extra, cv2.BORDER_REPLICATE)
        else:
            left_p, right_p = left, right
        width_left = pad_l + left.shape[1] + pad_r
        if self._wls is not None:  # the WLS filter wants both views at one size
            width_left = left_p.shape[1]
        raw_left = self._left.compute(np.ascontiguousarray(left_p[:, :width_left]),
                                      np.ascontiguousarray(right_p[:, :width_left]))
        crop = np.s_[:, pad_l:pad_l + left.shape[1]]
        if self._wls is not None:
            raw_right = self._right.compute(right_p, left_p)
            disp = self._wls.filter(raw_left, left_p, disparity_map_right=raw_right, right_view=right_p)
            disp = disp[crop].astype(np.float32) / _DISP_SCALE
            invalid = disp < p.min_disparity
        else:
            disp = raw_left.astype(np.float32) / _DISP_SCALE
            invalid = disp < p.min_disparity
            if self._right is not None:
                raw_right = self._right.compute(right_p, left_p)[:, :width_left]
                invalid |= self._left_right_mismatch(disp, raw_right)
            disp, invalid = disp[crop], invalid[crop]
            if p.fill_holes:
                disp = fill_from_background(disp, invalid)
                invalid = disp < p.min_disparity
            if p.median_radius > 0:
                disp = self._weighted_median(left, disp, invalid, median_regions)
        if not p.subpixel:
            disp = np.rint(disp)
        disp[invalid | ~np.isfinite(disp)] = self.invalid_value
        return disp.astype(np.float32, copy=False)

    def _weighted_median(self, guide: np.ndarray, disp: np.ndarray, invalid: np.ndarray,
                         regions: Sequence[Sequence[int]] | None) -> np.ndarray:
        """Return ``disp`` after the image-guided weighted median, in ``regions`` (x0, y0, x1, y1) only if given.

        Pixels outside the regions keep their unfiltered disparity.
        """
        p = self.params
        h, w = disp.shape
        out = disp.copy() if regions is not None else disp
        for x0, y0, x1, y1 in regions if regions is not None else [(0, 0, w, h)]:
            region = np.s_[y0:y1, x0:x1]
            # Invalid pixels do not vote (the mask); they stay invalid in the caller.
            out[region] = cv2.ximgproc.weightedMedianFilter(
                np.ascontiguousarray(guide[region]), np.ascontiguousarray(disp[region]), p.median_radius,
                sigma=_WMF_SIGMA, weightType=_WMF_WEIGHT, mask=(~invalid[region]).astype(np.uint8))
        return out

    def _left_right_mismatch(self, disp: np.ndarray, raw_right: np.ndarray) -> np.ndarray:
        """Return the pixels that fail the left-right check.

        Pixels whose right-view disparity (where the right view has one) differs by more than
        ``disp12_max_diff``; the right matcher reports negated disparities.
        """
        p = self.params
        if p.disp12_max_diff < 0:
            return np.zeros(disp.shape, bool)
        h, w = disp.shape
        valid = disp >= p.min_disparity
        x_right = np.arange(w)[None, :] - np.rint(np.where(valid, disp, 0)).astype(np.int64)
        inside = valid & (x_right >= 0) & (x_right < w)
        back = -raw_right[np.arange(h)[:, None], np.clip(x_right, 0, w - 1)].astype(np.float32) / _DISP_SCALE
        back_valid = back >= p.min_disparity
        return inside & back_valid & (np.abs(disp - back) > p.disp12_max_diff)

    def match_windows(self, boxes: Sequence[Sequence[float]], width: int, height: int) -> list[list[int]]:
        """Return the image windows that are matched for the boxes.

        Image windows (x0, y0, x1, y1) that are matched for the boxes: each box plus
        ``roi_margin`` context on every side plus, to its left, the disparity search reach
        (and to its right for negative disparities); overlapping windows are merged.
        """
        p = self.params
        reach_left = max(0, p.min_disparity + p.disparity_range - 1)
        reach_right = max(0, -p.min_disparity)
        m = p.roi_margin + p.correlation_window_size // 2 + p.median_radius
        windows = []
        for box in boxes:
            if len(box) != 4:
                raise ValueError(f"boxes: expected (x0, y0, x1, y1), got {box!r}")
            x0, y0 = max(0, math.floor(box[0])), max(0, math.floor(box[1]))
            x1, y1 = min(width, math.ceil(box[2])), min(height, math.ceil(box[3]))
            if x1 <= x0 or y1 <= y0:
                continue
            windows.append([max(0, x0 - m - reach_left), max(0, y0 - m),
                            min(width, x1 + m + reach_right), min(height, y1 + m)])
        return _merge_rectangles(windows)

    def compute_boxes(self, left, right, boxes: Sequence[Sequence[float]]) -> np.ndarray:
        """Full-size disparity computed only for the boxes (x0, y0, x1, y1), invalid elsewhere.

        Inside the boxes the result equals full-frame matching up to the influence of image
        content beyond ``roi_margin`` (SGM paths run across the whole image) and of the region
        the weighted median filters (a box grown by the radius: its result differs from the
        filter over a larger region by a fraction of a pixel on a few per cent of the pixels).
        """
        left_g, right_g = _as_grey("left", left), _as_grey("right", right)
        if left_g.shape != right_g.shape:
            raise ValueError(f"right: shape {right_g.shape} differs from left {left_g.shape}")
        h, w = left_g.shape
        out = np.full((h, w), self.invalid_value, np.float32)
        keep = np.zeros((h, w), bool)
        r = self.params.median_radius
        # The weighted median changes a box pixel only through the pixels within its radius, so it
        # runs on the boxes grown by the radius, not on the whole windows (most of their area is
        # context and search reach for the matcher).
        median_rects = []
        for box in boxes:
            x0, y0 = max(0, math.floor(box[0])), max(0, math.floor(box[1]))
            x1, y1 = max(x0, min(w, math.ceil(box[2]))), max(y0, min(h, math.ceil(box[3])))
            keep[y0:y1, x0:x1] = True
            if x1 > x0 and y1 > y0:
                median_rects.append([max(0, x0 - r), max(0, y0 - r), min(w, x1 + r), min(h, y1 + r)])
        median_rects = _merge_rectangles(median_rects)
        for x0, y0, x1, y1 in self.match_windows(boxes, w, h):
            window = np.s_[y0:y1, x0:x1]
            regions = [[max(x0, a) - x0, max(y0, b) - y0, min(x1, c) - x0, min(y1, d) - y0]
                       for a, b, c, d in median_rects if a < x1 and x0 < c and b < y1 and y0 < d]
            disp = self._compute_grey(np.ascontiguousarray(left_g[window]), np.ascontiguousarray(right_g[window]),
                                      regions)
            out[window] = np.where(keep[window], disp, out[window])
        return out
