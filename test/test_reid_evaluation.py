"""CMC/AP on hand-made distance matrices, split protocol, resolution sweep, evaluate()."""
from dataclasses import dataclass, field

import numpy as np
import pytest

from bifocal_reid_ros.reid.datasets import JUNK_ID, ReidDataset
from bifocal_reid_ros.reid.evaluation import (FeatureCache, cmc_and_ap, degrade, evaluate,
                                              fixed_trial, parse_methods, random_trials)


def test_single_shot_3x3_cmc_and_ap():
    dist = [[0.1, 0.5, 0.9],   # true match g0 first            -> rank 1, AP 1
            [0.2, 0.8, 0.3],   # g0 (.2), g2 (.3), then g1 (.8)  -> rank 3, AP 1/3
            [0.4, 0.6, 0.5]]   # g0 (.4), g2 (.5) true           -> rank 2, AP 1/2
    cmc, ap = cmc_and_ap(dist, [1, 2, 3], [1, 2, 3])
    np.testing.assert_allclose(cmc, [1 / 3, 2 / 3, 1.0])
    np.testing.assert_allclose(ap, [1.0, 1 / 3, 1 / 2])
    assert ap.mean() == pytest.approx(11 / 18)


def test_multi_match_with_junk_rules_4x4():
    # Probe id 5 seen by camera 1; a probe of id 8 has no match and is left out.
    gallery_ids = [5, 7, 5, JUNK_ID]
    gallery_cams = [1, 2, 2, 2]
    dist = [[0.3, 0.5, 0.7, 0.05],
            [0.9, 0.1, 0.2, 0.3]]
    # Without cameras: the -1 image (closest) is dropped; ranking g0(5) g1(7) g2(5):
    # hits at 1 and 3 -> AP = (1/1 + 2/3) / 2 = 5/6.
    cmc, ap = cmc_and_ap(dist, [5, 8], gallery_ids)
    np.testing.assert_allclose(ap, [5 / 6])
    np.testing.assert_allclose(cmc, [1.0, 1.0, 1.0, 1.0])
    # Market rule: g0 is the probe's id in the probe's camera -> junk too; ranking g1(7)
    # g2(5): hit at 2 -> AP 1/2, first match at rank 2.
    cmc, ap = cmc_and_ap(dist, [5, 8], gallery_ids, [1, 1], gallery_cams)
    np.testing.assert_allclose(ap, [0.5])
    np.testing.assert_allclose(cmc, [0.0, 1.0, 1.0, 1.0])


def test_cmc_rejects_bad_input():
    with pytest.raises(ValueError, match="dist"):
        cmc_and_ap(np.zeros((2, 3)), [1, 2], [1, 2])
    with pytest.raises(ValueError, match="no probe"):
        cmc_and_ap(np.zeros((1, 2)), [1], [2, 3])
    with pytest.raises(ValueError, match="probe_cams"):
        cmc_and_ap(np.zeros((1, 1)), [1], [1], probe_cams=[1])


def two_camera_ids(n_ids, per_camera):
    pids = np.repeat(np.arange(100, 100 + n_ids), 2 * per_camera)
    cams = np.tile(np.repeat([1, 2], per_camera), n_ids)
    return pids, cams


def test_random_splits_are_disjoint_single_shot_and_seeded():
    pids, cams = two_camera_ids(62, 3)
    trials = random_trials(pids, cams, n_trials=4, seed=0)
    for t in trials:
        train_ids, test_ids = set(pids[t.train]), set(pids[t.probe])
        assert len(train_ids) == 31 and len(test_ids) == 31
        assert not train_ids & test_ids
        assert t.train.size == 31 * 6  # every image of the train identities
        assert sorted(pids[t.probe]) == sorted(pids[t.gallery]) == sorted(test_ids)
        assert set(cams[t.probe]) == {2} and set(cams[t.gallery]) == {1}
    assert len({tuple(t.probe) for t in trials}) == 4
    again = random_trials(pids, cams, n_trials=4, seed=0)
    assert all(np.array_equal(a.probe, b.probe) and np.array_equal(a.train, b.train)
               for a, b in zip(trials, again))
    other = random_trials(pids, cams, n_trials=1, seed=1)[0]
    assert not np.array_equal(other.probe, trials[0].probe)
    swapped = random_trials(pids, cams, n_trials=1, seed=0, swap=True)[0]
    assert set(cams[swapped.probe]) == {1} and set(cams[swapped.gallery]) == {2}


def test_splits_skip_identities_missing_a_camera_and_allow_all_test():
    pids, cams = two_camera_ids(10, 1)
    pids = np.r_[pids, 500, JUNK_ID, JUNK_ID]  # 500 only in camera 1; junk in both
    cams = np.r_[cams, 1, 1, 2]
    t = random_trials(pids, cams, n_trials=1, train_fraction=0.0)[0]
    assert t.train.size == 0
    assert sorted(pids[t.probe]) == list(range(100, 110))
    with pytest.raises(ValueError, match="too few"):
        random_trials(pids[:4], cams[:4])
    with pytest.raises(ValueError, match="two cameras"):
        random_trials(pids[cams == 1], cams[cams == 1])


def test_fixed_trial_uses_the_data_set_split():
    ds = ReidDataset("m", "market", tuple("abcdef"), np.array([3, 3, 0, JUNK_ID, 2, 2]),
                     np.array([1, 2, 1, 1, 1, 2]),
                     np.array(["train", "train", "gallery", "gallery", "query", "gallery"]))
    t = fixed_trial(ds)
    assert t.train.tolist() == [0, 1] and t.probe.tolist() == [4] and t.gallery.tolist() == [2, 3, 5]


def test_degrade_removes_detail_below_the_level():
    stripes = np.zeros((8, 4, 3), np.uint8)
    stripes[:, ::2] = 255  # one-pixel columns: gone at half resolution
    assert np.array_equal(degrade(stripes, 100, (8, 4)), stripes)
    half = degrade(stripes, 50, (8, 4))
    assert half.shape == (8, 4, 3)
    assert int(half.max()) - int(half.min()) <= 1 and abs(int(half[0, 0, 0]) - 128) <= 1
    blocks = np.zeros((8, 4, 3), np.uint8)
    blocks[:, 2:] = 255  # two-pixel-wide structure survives 50 %
    assert int(degrade(blocks, 50, (8, 4))[:, 3].min()) == 255
    with pytest.raises(ValueError, match="level"):
        degrade(stripes, 0, (8, 4))


@dataclass
class ColourExtractor:
    """Mean colour of the top and bottom halves: identifies a person painted in flat colours."""
    name: str = "lomo"
    settings: dict = field(default_factory=dict)
    dim: int = 6
    input_size: tuple = (16, 8)

    def __call__(self, images):
        top = images[:, :8].mean(axis=(1, 2))
        bottom = images[:, 8:].mean(axis=(1, 2))
        return np.hstack([top, bottom]).astype(np.float32)


class MemoryDataset(ReidDataset):
    def load_images(self, indices=None):
        return [self.paths[i] for i in indices]


def test_evaluate_scores_separable_people_perfectly():
    rng = np.random.default_rng(0)
    colours = rng.integers(0, 256, size=(12, 2, 3))
    images, pids, cams = [], [], []
    for pid in range(12):
        for cam in (1, 2):
            for _ in range(2):
                image = np.empty((16, 8, 3), np.uint8)
                image[:8], image[8:] = colours[pid, 0], colours[pid, 1]
                image = np.clip(image + rng.integers(-3, 4, image.shape), 0, 255).astype(np.uint8)
                images.append(image)
                pids.append(pid)
                cams.append(cam)
    ds = MemoryDataset("mem", "generic", tuple(images), np.array(pids), np.array(cams))
    trials = random_trials(ds.person_ids, ds.camera_ids, n_trials=2, seed=0)
    result = evaluate(ds, ["lomo+euclidean", "lomo+cosine", "lomo+xqda"], trials,
                      {"lomo": ColourExtractor()}, levels=(100, 50))
    assert set(result["methods"]) == {"lomo+euclidean", "lomo+cosine", "lomo+xqda"}
    eucl = result["methods"]["lomo+euclidean"]
    assert eucl["rank1"] == {"mean": 100.0, "std": 0.0} and eucl["mAP"]["mean"] == 100.0
    assert len(eucl["cmc"]) == 6 and eucl["cmc"][0] == 100.0
    assert set(result["sweep"]["lomo+xqda"]) == {"100", "50"}
    for scores in result["sweep"]["lomo+xqda"].values():
        assert set(scores) == {"rank1", "rank5", "rank10", "rank20", "mAP"}
    with pytest.raises(ValueError, match="methods"):
        evaluate(ds, ["lomo+svm"], trials, {"lomo": ColourExtractor()})


def test_parse_methods():
    assert parse_methods(["gog+xqda"]) == [("gog+xqda", "gog", "xqda")]
    with pytest.raises(ValueError, match="hog"):
        parse_methods(["hog+xqda"])


def test_feature_cache_extracts_each_image_once_per_level():
    calls = []

    class CountingExtractor(ColourExtractor):
        def __call__(self, images):
            calls.append(len(images))
            return super().__call__(images)

    images = tuple(np.full((16, 8, 3), 10 * i, np.uint8) for i in range(5))
    ds = MemoryDataset("mem", "generic", images, np.arange(5), np.ones(5, int))
    cache = FeatureCache(ds, CountingExtractor())
    first = cache.get([3, 1])
    again = cache.get([1, 3, 4, 1])
    assert sum(calls) == 3
    np.testing.assert_array_equal(first[:, 0], [30, 10])  # mean colour = 10 * index
    np.testing.assert_array_equal(again[:, 0], [10, 30, 40, 10])
    cache.get([1], level=50)
    assert sum(calls) == 4
