"""SGM matcher: known shifts, invalid marking, parameter validation, ROI mode, Tsukuba target."""
import dataclasses

import numpy as np
import pytest

from bifocal_reid_ros.stereo.synthetic import synthetic_pair
from bifocal_reid_ros.stereo.sgm import (PARAMETER_RANGES, SgmMatcher, SgmParameters,
                                         fill_from_background, validation_error)


@pytest.mark.parametrize("shift", [7, 20])
@pytest.mark.parametrize("mode", [1, 3])
def test_constant_shift_is_recovered(shift, mode):
    left, right = synthetic_pair(240, 120, shift, seed=shift)
    m = SgmMatcher(SgmParameters(disparity_range=32, sgbm_mode=mode))
    d = m.compute(left, right)
    valid = d >= 0
    # the leftmost `shift` columns are not seen by the right camera; ignore the window border
    inner = np.s_[4:-4, shift + 4:-4]
    assert valid[inner].mean() > 0.99
    assert np.abs(d[inner][valid[inner]] - shift).max() <= 0.25


def test_invalid_is_min_disparity_minus_one_without_filling():
    left, right = synthetic_pair(200, 80, 10)
    p = SgmParameters(min_disparity=4, disparity_range=32, fill_holes=False, median_radius=0,
                      match_left_border=False, left_right_check=False)
    d = SgmMatcher(p).compute(left, right)
    # OpenCV cannot match the left border when its search range leaves the image
    assert np.all(d[:, :30] == 3.0)
    assert np.all((d == 3.0) | (d >= 4.0))
    x, y, w, h = SgmMatcher(p).valid_window(200, 80)
    assert (x, y) == (4 + 32 + 1 - 1, 1) and x + w == 200 - 1 - (1 + 4)


def test_bad_images_are_rejected():
    m = SgmMatcher(SgmParameters(disparity_range=32))
    img = np.zeros((50, 60), np.uint8)
    with pytest.raises(ValueError, match="right"):
        m.compute(img, np.zeros((50, 61), np.uint8))
    with pytest.raises(ValueError, match="left.*uint8"):
        m.compute(img.astype(np.float32), img)


@pytest.mark.parametrize("change, reason", [
    ({"disparity_range": 100}, "disparity_range 100 is not a multiple of 16"),
    ({"correlation_window_size": 4}, "correlation_window_size 4 must be odd"),
    ({"P1": 200.0, "P2": 12.0}, "P2 12 must be greater than P1 200"),
    ({"prefilter_cap": 64}, "prefilter_cap 64 is outside [1, 63]"),
    ({"stereo_algorithm": 0, "correlation_window_size": 3}, "must be >= 5 for block matching"),
    ({"speckle_size": 2.5}, "speckle_size 2.5 must be an integer"),
    ({"subpixel": 1}, "subpixel 1 must be a boolean"),
])
def test_validation_reasons(change, reason):
    params = dataclasses.replace(SgmParameters(), **change)
    assert reason in validation_error(params)
    with pytest.raises(ValueError, match=reason.split()[0]):
        SgmMatcher(params)


def test_defaults_valid_and_every_field_has_a_range():
    assert validation_error(SgmParameters()) is None
    assert set(PARAMETER_RANGES) == {f.name for f in dataclasses.fields(SgmParameters)}
    with pytest.raises(ValueError, match="unknown"):
        SgmParameters().replace(block_size=5)


def test_block_matching_runs():
    left, right = synthetic_pair(200, 80, 12)
    matcher = SgmMatcher(SgmParameters(stereo_algorithm=0, correlation_window_size=9, disparity_range=32))
    d = matcher.compute(left, right)
    inner = d[10:-10, 50:-10]
    assert np.median(inner[inner >= 0]) == pytest.approx(12, abs=0.25)


def test_fill_takes_the_farther_neighbour():
    d = np.array([[5, 0, 0, 9, 0], [0, 0, 3, 0, 0]], np.float32)
    filled = fill_from_background(d, d == 0)
    np.testing.assert_array_equal(filled, [[5, 5, 5, 9, 9], [3, 3, 3, 3, 3]])


def test_roi_equals_full_frame_inside_boxes():
    # piecewise shifts so the result is not trivially constant
    left, right = synthetic_pair(400, 260, 9, seed=3)
    l2, r2 = synthetic_pair(400, 260, 21, seed=4)
    left[100:180, 200:300], right[100:180, 200 - 21 + 9:300 - 21 + 9] = l2[100:180, 200:300], l2[100:180, 200:300]
    m = SgmMatcher(SgmParameters(disparity_range=32))
    full = m.compute(left, right)
    boxes = [(180, 90, 320, 190), (40, 20, 90, 60)]
    roi = m.compute_boxes(left, right, boxes)
    inside = np.zeros(full.shape, bool)
    for x0, y0, x1, y1 in boxes:
        inside[y0:y1, x0:x1] = True
    assert np.all(roi[~inside] == -1)
    agree = np.abs(roi[inside] - full[inside]) <= 0.25
    assert agree.mean() > 0.99


def test_roi_median_equals_the_median_over_the_matched_window():
    # ROI mode filters only the boxes grown by the median radius; inside the boxes that must give
    # what filtering the whole matched window gives. The patch edges lie just outside the box, so
    # the box's border pixels have neighbours across a disparity edge.
    left, right = synthetic_pair(400, 260, 9, seed=3)
    l2, _ = synthetic_pair(400, 260, 21, seed=4)
    left[100:180, 200:300], right[100:180, 200 - 21 + 9:300 - 21 + 9] = l2[100:180, 200:300], l2[100:180, 200:300]
    m = SgmMatcher(SgmParameters(disparity_range=32, median_radius=5))
    box = (203, 103, 297, 177)
    (x0, y0, x1, y1), = m.match_windows([box], 400, 260)
    window = m.compute(left[y0:y1, x0:x1], right[y0:y1, x0:x1])
    roi = m.compute_boxes(left, right, [box])
    inside = np.s_[box[1]:box[3], box[0]:box[2]]
    np.testing.assert_array_equal(roi[inside], window[box[1] - y0:box[3] - y0, box[0] - x0:box[2] - x0])


def test_tsukuba_accuracy_target(shared_data):
    from bifocal_reid_ros.stereo.datasets import load_tsukuba
    from bifocal_reid_ros.stereo.evaluation import bad_n
    sample = load_tsukuba(shared_data)
    d = SgmMatcher(SgmParameters(disparity_range=sample.disparity_range)).compute(sample.left, sample.right)
    assert bad_n(d, sample.gt, 1.0) <= 4.0
