"""Re-id feature extractors: interface, LOMO, GOG."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.linalg

from bifocal_reid_ros.reid import gog, lomo
from bifocal_reid_ros.reid.datasets import ReidDataset, load_dataset
from bifocal_reid_ros.reid.evaluation import evaluate, random_trials
from bifocal_reid_ros.reid.features import (
    GALLERY_SIZE,
    extract,
    make_extractor,
    resample_crop,
)

H, W = GALLERY_SIZE


def synthetic_person(top, bottom, seed, size=GALLERY_SIZE):
    """A crop with a `top` shirt colour, `bottom` trouser colour and textured noise."""
    height, width = size
    rng = np.random.default_rng(seed)
    image = np.empty((height, width, 3), dtype=np.float64)
    image[: height // 2] = top
    image[height // 2:] = bottom
    # Horizontal stripes of texture so SILTP and gradients have something to see.
    image *= 1.0 + 0.25 * np.sin(np.arange(height) / 2.0)[:, None, None]
    image += rng.normal(0.0, 6.0, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)


PERSON_A = synthetic_person((200, 40, 40), (40, 40, 150), seed=1)
PERSON_B = synthetic_person((40, 160, 60), (150, 150, 150), seed=2)


@pytest.fixture(scope="module")
def lomo_extractor():
    return make_extractor("lomo")


@pytest.fixture(scope="module")
def gog_extractor():
    return make_extractor("gog")


# --- dimensions --------------------------------------------------------------------------

def test_lomo_dimension_from_the_paper_arithmetic(lomo_extractor):
    # Window rows per level: 128x48 -> (128-10)//5+1 = 24; 64x24 -> 11; 32x12 -> 5.
    rows = (128 - 10) // 5 + 1 + (64 - 10) // 5 + 1 + (32 - 10) // 5 + 1
    assert rows == 40
    # HSV 8^3 bins plus SILTP 3^4 bins at two radii; R = 5 fits every level (12 >= 11).
    expected = (8**3 + 2 * 3**4) * rows
    assert expected == 26960
    assert lomo_extractor.dim == expected
    features = lomo_extractor(np.stack([PERSON_A, PERSON_B]))
    assert features.shape == (2, 26960) and features.dtype == np.float32


@pytest.mark.parametrize("space, channels", [("rgb", 3), ("lab", 3), ("hsv", 3), ("nrng", 2)])
def test_gog_dimension_per_colour_space(space, channels):
    d = 5 + channels  # y, 4 orientation bins, colour
    patch = (d + 1) * (d + 2) // 2  # half-vectorised (d+1)x(d+1) SPD matrix
    region = (patch + 1) * (patch + 2) // 2
    expected = 7 * region
    assert expected == {3: 7 * 1081, 2: 7 * 703}[channels]
    extractor = make_extractor("gog", colour_spaces=[space])
    assert extractor.dim == expected
    assert extractor(PERSON_A[None]).shape == (1, expected)


def test_gog_fusion_dimension(gog_extractor):
    assert gog_extractor.dim == 3 * 7567 + 4921 == 27622
    assert gog_extractor(PERSON_A[None]).shape == (1, 27622)


# --- determinism, finiteness, normalisation -----------------------------------------------

@pytest.mark.parametrize("name", ["lomo", "gog"])
def test_deterministic_finite_and_batch_independent(name, lomo_extractor, gog_extractor):
    extractor = {"lomo": lomo_extractor, "gog": gog_extractor}[name]
    rng = np.random.default_rng(5)
    noise = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    batch = np.stack([PERSON_A, PERSON_B, noise, np.zeros((H, W, 3), np.uint8)])
    first = extractor(batch)
    again = extractor(batch.copy())
    assert np.array_equal(first, again)
    assert np.isfinite(first).all()
    # A crop's features do not depend on the other crops in its batch.
    assert np.array_equal(extractor(batch[1:2])[0], first[1])


def test_gog_batch_of_several_chunks_is_deterministic_and_batch_independent(gog_extractor):
    # Nine crops span three chunks of the batch, described by worker threads.
    batch = np.random.default_rng(6).integers(0, 256, (9, H, W, 3), dtype=np.uint8)
    whole = gog_extractor(batch)
    assert np.array_equal(whole, gog_extractor(batch))
    for index in (0, 5, 8):
        assert np.array_equal(whole[index], gog_extractor(batch[index:index + 1])[0])


def test_lomo_parts_are_unit_norm(lomo_extractor):
    features = lomo_extractor(np.stack([PERSON_A, PERSON_B]))
    colour, texture = 512 * 40, 81 * 40
    for part in (
        features[:, :colour],
        features[:, colour:colour + texture],
        features[:, colour + texture:],
    ):
        np.testing.assert_allclose(np.linalg.norm(part, axis=1), 1.0, rtol=1e-5)
    assert features.min() >= 0.0


# --- invariances ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["lomo", "gog"])
@pytest.mark.parametrize("shift", [2, 4])
def test_horizontal_shift_stays_closer_than_another_person(
    name, shift, lomo_extractor, gog_extractor
):
    extractor = {"lomo": lomo_extractor, "gog": gog_extractor}[name]
    shifted = np.roll(PERSON_A, shift, axis=1)
    a, a_shifted, b = extractor(np.stack([PERSON_A, shifted, PERSON_B]))
    assert np.linalg.norm(a - a_shifted) < np.linalg.norm(a - b)


def test_retinex_removes_most_of_a_uniform_brightness_change():
    darker = (PERSON_A.astype(np.float64) * 0.6).round().astype(np.uint8)
    pixels = np.stack([PERSON_A, darker]).astype(np.float64) / 255.0
    raw_change = np.abs(pixels[0] - pixels[1]).mean()
    retinex = lomo.msrcr(np.stack([PERSON_A, darker]), [5.0, 20.0], [0.01, 0.99])
    retinex_change = np.abs(retinex[0] - retinex[1]).mean()
    assert raw_change > 0.1
    assert retinex_change < 0.25 * raw_change


def test_brightness_change_moves_lomo_less_than_raw_pixels(lomo_extractor):
    darker = (PERSON_A.astype(np.float64) * 0.6).round().astype(np.uint8)
    a, a_dark, b = lomo_extractor(np.stack([PERSON_A, darker, PERSON_B]))
    raw = [p.astype(np.float64).ravel() for p in (PERSON_A, darker, PERSON_B)]
    raw_ratio = np.linalg.norm(raw[0] - raw[1]) / np.linalg.norm(raw[0] - raw[2])
    lomo_ratio = np.linalg.norm(a - a_dark) / np.linalg.norm(a - b)
    assert lomo_ratio < raw_ratio
    assert lomo_ratio < 1.0


# --- LOMO building blocks, hand-computed ---------------------------------------------------

def test_siltp_code_of_a_hand_made_neighbourhood():
    grey = np.full((1, 3, 3), 0.5)
    grey[0, 1, 2] = 0.7  # right: > 1.3 * 0.5 -> 2
    grey[0, 0, 1] = 0.5  # up: equal -> 0
    grey[0, 1, 0] = 0.3  # left: < 0.7 * 0.5 -> 1
    grey[0, 2, 1] = 0.36  # down: inside [0.35, 0.65] -> 0
    codes = lomo.siltp(grey, tau=0.3, radius=1)
    assert codes[0, 1, 1] == 2 + 0 * 3 + 1 * 9 + 0 * 27


def test_row_max_histograms_of_a_hand_made_pattern():
    pattern = np.zeros((1, 10, 15), dtype=np.int64)
    pattern[:, :, 5:10] = 1
    pattern[:, :, 10:12] = 2
    # Windows: columns 0-9 -> {0: 50, 1: 50}; columns 5-14 -> {0: 30, 1: 50, 2: 20}.
    hist = lomo.row_max_histograms(pattern, bins=3, block=10, step=5)
    assert hist.shape == (1, 1, 3)
    assert hist[0, 0].tolist() == [50, 50, 20]


# --- GOG building blocks against direct computation --------------------------------------

def _half_vector(matrix):
    rows, cols = np.triu_indices(matrix.shape[0])
    return matrix[rows, cols] * np.where(rows == cols, 1.0, np.sqrt(2.0))


def _reference_gaussian_vector(samples, weights, epsilon0=0.001):
    """GOG flattening of a weighted Gaussian, via np.cov and scipy's logm."""
    weights = weights / weights.sum()
    mean = weights @ samples
    covariance = np.cov(samples, rowvar=False, aweights=weights, bias=True)
    d = mean.size
    covariance = covariance + epsilon0 * max(np.trace(covariance), 0.01) * np.eye(d)
    embedded = np.block(
        [[covariance + np.outer(mean, mean), mean[:, None]], [mean[None, :], np.ones((1, 1))]]
    )
    embedded /= np.linalg.det(covariance) ** (1.0 / (d + 1))
    return _half_vector(np.real(scipy.linalg.logm(embedded)))


@pytest.mark.filterwarnings("ignore:logm result may be inaccurate")  # error estimate ~1e-12
def test_gog_matches_a_direct_patch_and_region_computation():
    extractor = make_extractor("gog", colour_spaces=["rgb"])
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    features = np.concatenate(
        [gog.shared_channels(image[None]), gog.colour_channels(image[None], "rgb")], axis=3
    )[0]
    cols = (W - 5) // 2 + 1
    # First strip: image rows 0-31 hold patch rows 0-13 (5x5 patches at stride 2, equal
    # pixel weights); patches weighted by their centre column, sigma = W / 4.
    strip = np.array([
        _reference_gaussian_vector(
            features[2 * r:2 * r + 5, 2 * c:2 * c + 5].reshape(25, -1), np.ones(25)
        )
        for r in range(14) for c in range(cols)
    ])
    centres = np.tile(np.arange(cols) * 2 + 2.0, 14)
    weights = np.exp(-((centres - (W - 1) / 2) ** 2) / (2 * (W / 4) ** 2))
    expected = _reference_gaussian_vector(strip, weights)
    output = extractor(image[None])[0]
    assert expected.size == 1081
    np.testing.assert_allclose(output[:1081], expected, rtol=1e-4, atol=1e-4)


def test_gog_fusion_is_the_concatenation_of_the_colour_spaces():
    # Spaces of equal dimension share the batched passes: each must keep its own channels
    # and its place in the configured order.
    images = np.stack([PERSON_A, PERSON_B])
    order = ["nrng", "hsv", "rgb", "lab"]
    fused = make_extractor("gog", colour_spaces=order)(images)
    alone = [make_extractor("gog", colour_spaces=[space])(images) for space in order]
    np.testing.assert_allclose(fused, np.concatenate(alone, axis=1), rtol=1e-5, atol=1e-6)


def test_gradient_orientation_bins_of_ramps():
    ramp = np.arange(W, dtype=np.uint8) * 2
    horizontal = np.broadcast_to(ramp[None, :, None], (H, W, 3))
    vertical = np.broadcast_to((np.arange(H, dtype=np.uint8) * 2)[:, None, None], (H, W, 3))
    diagonal_grey = (np.arange(H)[:, None] + np.arange(W)[None, :]).astype(np.uint8)
    diagonal = np.broadcast_to(diagonal_grey[..., None], (H, W, 3))
    channels = gog.shared_channels(np.stack([horizontal, vertical, diagonal]))
    inner = channels[:, 5:-5, 5:-5]
    step = 2 / 255  # central difference of a ramp rising 2 per pixel
    np.testing.assert_allclose(inner[0, ..., 1], step)  # 0 degrees: rising to the right
    np.testing.assert_allclose(inner[0, ..., 2:], 0.0, atol=1e-12)
    np.testing.assert_allclose(inner[1, ..., 2], step)  # 90 degrees: rising downwards
    np.testing.assert_allclose(inner[1, ..., [1, 3, 4]], 0.0, atol=1e-12)
    # 45 degrees: magnitude sqrt(2) / 255 split equally between the 0 and 90 degree bins.
    np.testing.assert_allclose(inner[2, ..., 1], np.sqrt(2) / 255 / 2)
    np.testing.assert_allclose(inner[2, ..., 2], np.sqrt(2) / 255 / 2)
    # y runs from 0 at the top row to 1 at the bottom row.
    assert channels[0, 0, 0, 0] == 0.0 and channels[0, -1, 0, 0] == 1.0


def test_nrng_chromaticity():
    image = np.array([[[60, 30, 10], [0, 0, 0]]], dtype=np.uint8)[None]
    chroma = gog.colour_channels(image, "nrng")[0, 0]
    np.testing.assert_allclose(chroma[0], [0.6, 0.3])
    np.testing.assert_allclose(chroma[1], [1 / 3, 1 / 3])  # black: neutral


# --- resampling ----------------------------------------------------------------------------

def test_resample_crop_shrinks_with_area_averaging():
    # 3x shrink: each output pixel is one 3x3 block whose centre alone is 255. Area
    # averaging gives 255 / 9 = 28.3 -> 28; bilinear sampling would hit the centre (255).
    image = np.zeros((3 * H, 3 * W, 3), dtype=np.uint8)
    image[1::3, 1::3] = 255
    out = resample_crop(image)
    assert out.shape == (H, W, 3) and out.dtype == np.uint8
    assert (out == 28).all()


def test_resample_crop_enlarges_bilinearly():
    # Columns [0, 200] to width 4: pixel-centre sampling at -0.25, 0.25, 0.75, 1.25
    # (clamped at the border) -> 0, 50, 150, 200.
    image = np.zeros((64, 2, 3), dtype=np.uint8)
    image[:, 1] = 200
    out = resample_crop(image, (128, 4))
    assert out.shape == (128, 4, 3)
    assert (out[:, :, 0] == [0, 50, 150, 200]).all()


def test_resample_crop_at_size_is_an_unchanged_copy():
    out = resample_crop(PERSON_A)
    assert np.array_equal(out, PERSON_A) and out is not PERSON_A


def test_extract_resamples_and_batches(lomo_extractor):
    small = cv2.resize(PERSON_B, (24, 64), interpolation=cv2.INTER_AREA)
    features = extract(lomo_extractor, [PERSON_A, small])
    assert features.shape == (2, 26960)
    assert np.array_equal(features[0], lomo_extractor(PERSON_A[None])[0])
    assert np.array_equal(features[1], lomo_extractor(resample_crop(small)[None])[0])


# --- settings ------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["lomo", "gog"])
def test_settings_round_trip_through_json(name):
    extractor = make_extractor(name)
    assert extractor.name == name
    assert extractor.input_size == GALLERY_SIZE
    settings = json.loads(json.dumps(extractor.settings))
    assert settings == extractor.settings
    assert make_extractor(name, **settings).settings == settings


def test_settings_change_the_dimension():
    assert make_extractor("lomo", hsv_bins=[4, 4, 4]).dim == (4**3 + 2 * 81) * 40
    assert make_extractor("gog", num_regions=3, colour_spaces=["rgb"]).dim == 3 * 1081


# --- bad input -----------------------------------------------------------------------------

@pytest.mark.parametrize(
    "images, message",
    [
        (np.zeros((1, H, W, 3), np.float32), "dtype float32"),
        (np.full((1, H, W, 3), np.nan), "dtype float64"),
        (np.zeros((1, H, W, 4), np.uint8), r"\(1, 128, 48, 4\)"),
        (np.zeros((H, W, 3), np.uint8), r"\(128, 48, 3\)"),
        (np.zeros((0, H, W, 3), np.uint8), "empty batch"),
        (np.zeros((1, 64, 24, 3), np.uint8), r"\(64, 24\)"),
        ([[0]], "list"),
    ],
)
@pytest.mark.parametrize("name", ["lomo", "gog"])
def test_bad_batches_raise_value_error(name, images, message, lomo_extractor, gog_extractor):
    extractor = {"lomo": lomo_extractor, "gog": gog_extractor}[name]
    with pytest.raises(ValueError, match="images") as error:
        extractor(images)
    assert error.match(message)


def test_bad_crops_and_settings_raise_value_error(lomo_extractor):
    with pytest.raises(ValueError, match="crops is empty"):
        extract(lomo_extractor, [])
    with pytest.raises(ValueError, match=r"crops\[1\].*\(10, 10, 4\)"):
        extract(lomo_extractor, [PERSON_A, np.zeros((10, 10, 4), np.uint8)])
    with pytest.raises(ValueError, match="image.*dtype float64"):
        resample_crop(np.zeros((10, 10, 3)))
    with pytest.raises(ValueError, match="size"):
        resample_crop(PERSON_A, (0, 48))
    with pytest.raises(ValueError, match="'sift'"):
        make_extractor("sift")
    with pytest.raises(ValueError, match="blocksize"):
        make_extractor("lomo", blocksize=10)
    with pytest.raises(ValueError, match="tau.*-1"):
        make_extractor("lomo", tau=-1)
    with pytest.raises(ValueError, match="block_size"):
        make_extractor("lomo", block_size=7)
    with pytest.raises(ValueError, match="colour_spaces.*'xyz'"):
        make_extractor("gog", colour_spaces=["xyz"])
    with pytest.raises(ValueError, match="input_size"):
        make_extractor("gog", input_size=[4, 4])


# --- real data -----------------------------------------------------------------------------

def _load_pku(root):
    people = sorted(p for p in root.iterdir() if p.is_dir())
    crops = {camera: [] for camera in ("01", "02")}
    for person in people:
        for camera in crops:
            bgr = cv2.imread(str(person / f"{camera}_1.png"))
            assert bgr is not None, f"unreadable {person / f'{camera}_1.png'}"
            crops[camera].append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return crops["01"], crops["02"]


@pytest.mark.parametrize("name", ["lomo", "gog"])
def test_same_person_is_closer_across_cameras_on_pku(pku_reid, name):
    gallery, probe = _load_pku(pku_reid)
    # GOG in one colour space keeps the test fast; the fusion is covered by the unit tests.
    settings = {"colour_spaces": ["rgb"]} if name == "gog" else {}
    extractor = make_extractor(name, **settings)
    g, p = extract(extractor, gallery), extract(extractor, probe)
    distances = np.linalg.norm(g[:, None, :] - p[None, :, :], axis=2)
    same = np.diag(distances)
    different = distances[~np.eye(len(same), dtype=bool)]
    assert same.mean() < different.mean()


# Measured with this configuration (3 splits, seed 0): LOMO+XQDA rank-1 51.6 +- 4.6, mAP 67.7 +- 3.3;
# GOG(RGB)+XQDA rank-1 52.7 +- 1.5, mAP 69.9 +- 1.4 (all 16 images per train id, 10 splits: LOMO 54.8 /
# 70.4, full GOG 70.6 / 81.0, docs/results/reid). Floors about 20 points under: a split's std is up to 11
# points, while Euclidean distances on the same features reach ~20 and chance is 3 %.
FLOORS = {"lomo": (30.0, 45.0), "gog": (30.0, 45.0)}


@pytest.mark.parametrize("name", ["lomo", "gog"])
def test_xqda_rank1_and_map_floors_on_pku_splits(pku_reid, name):
    """Single-shot CMC over random 31/31 identity splits, 4 of the 8 orientations per camera
    (GOG in RGB only) to keep the extraction to about a minute."""
    dataset = load_dataset(pku_reid, "pku")
    keep = [i for i, p in enumerate(dataset.paths) if Path(p).stem.split("_")[1] in ("1", "3", "5", "7")]
    half = ReidDataset(dataset.name, dataset.layout, tuple(dataset.paths[i] for i in keep),
                       dataset.person_ids[keep], dataset.camera_ids[keep])
    extractor = make_extractor(name, **({"colour_spaces": ["rgb"]} if name == "gog" else {}))
    trials = random_trials(half.person_ids, half.camera_ids, 3, seed=0)
    scores = evaluate(half, [f"{name}+xqda"], trials, {name: extractor})["methods"][f"{name}+xqda"]
    rank1_floor, map_floor = FLOORS[name]
    assert scores["rank1"]["mean"] >= rank1_floor, scores["rank1"]
    assert scores["mAP"]["mean"] >= map_floor, scores["mAP"]


# --- benchmark -----------------------------------------------------------------------------

def test_bench_features_reports_every_configuration():
    from bifocal_reid_ros.bench.features import bench_features

    times = bench_features(batch=1, repeats=1, clock="cpu")
    assert set(times) == {"lomo", "gog", "gog_rgb", "gog_lab", "gog_hsv", "gog_nrng"}
    assert all(t > 0 for t in times.values())
    with pytest.raises(ValueError, match="clock.*'gpu'"):
        bench_features(clock="gpu")
