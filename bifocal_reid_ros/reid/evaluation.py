"""Re-id evaluation: CMC and mAP, the random-split single-shot protocol, the resolution sweep.

Ranking (``cmc_and_ap``): gallery items are sorted by distance (stable, so ties keep gallery
order). Junk items are dropped from a probe's ranking before scoring: gallery person id
``JUNK_ID`` and, when cameras are given, gallery images of the probe's own id seen by the
probe's own camera (the Market-1501 rule). Probes without any remaining true match are left
out. AP is the non-interpolated average precision (mean precision at each true match).

Protocol (``random_trials``): identities seen by both cameras are split at random into
train/test halves per trial; the test half gives one random image per identity from the
gallery camera and one from the probe camera (single shot); the metric trains on every image
of the train half. A data set with a fixed split (Market-1501) gives one ``fixed_trial``.

Resolution sweep (``degrade``): probe and gallery crops at the model input size are shrunk to
a percentage of it (INTER_AREA) and brought back (INTER_LINEAR); the metric is still trained
at full resolution. Features are extracted once per image and level (``FeatureCache``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from bifocal_reid_ros.reid.datasets import JUNK_ID, ReidDataset
from bifocal_reid_ros.reid.features import FEATURES, resample_crop
from bifocal_reid_ros.reid.xqda import XqdaModel, cosine_distance, euclidean_distance

RANKS = (1, 5, 10, 20)
SWEEP_LEVELS = (100, 95, 90, 75, 50, 25)
METRICS = ("xqda", "euclidean", "cosine")
DEFAULT_METHODS = ("lomo+xqda", "gog+xqda", "lomo+euclidean", "gog+euclidean")
CMC_LENGTH = 50  # ranks kept in the reported mean CMC curve
_BATCH = 64


def cmc_and_ap(dist, probe_ids, gallery_ids, probe_cams=None, gallery_cams=None):
    """CMC curve (fraction matched within rank k, k = 1..G) and AP of every valid probe."""
    dist = np.asarray(dist, dtype=np.float64)
    probe_ids, gallery_ids = np.asarray(probe_ids), np.asarray(gallery_ids)
    if dist.ndim != 2 or dist.shape != (probe_ids.size, gallery_ids.size):
        raise ValueError(f"dist: expected shape ({probe_ids.size}, {gallery_ids.size}), got {dist.shape}")
    if (probe_cams is None) != (gallery_cams is None):
        raise ValueError("probe_cams: give cameras for both probe and gallery, or for neither")
    order = np.argsort(dist, axis=1, kind="stable")
    ranked_ids = gallery_ids[order]
    junk = ranked_ids == JUNK_ID
    if probe_cams is not None:
        probe_cams, gallery_cams = np.asarray(probe_cams), np.asarray(gallery_cams)
        if probe_cams.shape != probe_ids.shape or gallery_cams.shape != gallery_ids.shape:
            raise ValueError("probe_cams: camera arrays must match the id arrays in length")
        junk |= (ranked_ids == probe_ids[:, None]) & (gallery_cams[order] == probe_cams[:, None])
    kept = ~junk
    match = (ranked_ids == probe_ids[:, None]) & kept
    valid = match.any(axis=1)
    if not valid.any():
        raise ValueError("probe_ids: no probe has a true match in the gallery")
    match, kept = match[valid], kept[valid]
    position = np.cumsum(kept, axis=1)  # 1-based rank among non-junk items
    first = np.where(match, position, np.iinfo(np.int64).max).min(axis=1)
    cmc = np.mean(first[:, None] <= np.arange(1, dist.shape[1] + 1)[None, :], axis=0)
    hits = np.cumsum(match, axis=1)
    precision = np.where(match, hits / np.maximum(position, 1), 0.0)
    ap = precision.sum(axis=1) / match.sum(axis=1)
    return cmc, ap


@dataclass(frozen=True)
class Trial:
    """Data set indices of one evaluation trial."""

    train: np.ndarray
    probe: np.ndarray
    gallery: np.ndarray


def camera_pair(camera_ids, swap: bool = False) -> tuple[int, int]:
    """(gallery camera, probe camera): the two lowest camera ids, reversed by ``swap``."""
    cameras = np.unique(camera_ids)
    if cameras.size < 2:
        raise ValueError(f"camera_ids: need two cameras, found {cameras.tolist()}")
    gallery, probe = int(cameras[0]), int(cameras[1])
    return (probe, gallery) if swap else (gallery, probe)


def _one_per_identity(rng, candidates, person_ids):
    shuffled = rng.permutation(candidates)
    _, first = np.unique(person_ids[shuffled], return_index=True)
    return np.sort(shuffled[first])


def random_trials(person_ids, camera_ids, n_trials: int = 10, seed: int = 0,
                  train_fraction: float = 0.5, swap: bool = False) -> list:
    """``n_trials`` random identity splits with single-shot probe/gallery selection."""
    person_ids, camera_ids = np.asarray(person_ids), np.asarray(camera_ids)
    if not (isinstance(n_trials, int) and n_trials >= 1):
        raise ValueError(f"n_trials: must be a positive integer, got {n_trials!r}")
    if not 0.0 <= train_fraction < 1.0:
        raise ValueError(f"train_fraction: must be in [0, 1), got {train_fraction!r}")
    gallery_cam, probe_cam = camera_pair(camera_ids, swap)
    in_gallery = np.unique(person_ids[camera_ids == gallery_cam])
    in_probe = np.unique(person_ids[camera_ids == probe_cam])
    eligible = np.intersect1d(in_gallery, in_probe)
    eligible = eligible[eligible >= 0]  # negative ids are junk, not people
    n_train = int(round(train_fraction * eligible.size))
    if eligible.size - n_train < 2 or (train_fraction > 0 and n_train < 2):
        raise ValueError(f"person_ids: {eligible.size} identities seen by both cameras are too few "
                         f"for a train fraction of {train_fraction}")
    rng = np.random.default_rng(seed)
    trials = []
    for _ in range(n_trials):
        ids = rng.permutation(eligible)
        train_ids, test_ids = ids[:n_train], ids[n_train:]
        is_test = np.isin(person_ids, test_ids)
        trials.append(Trial(
            train=np.flatnonzero(np.isin(person_ids, train_ids)),
            probe=_one_per_identity(rng, np.flatnonzero(is_test & (camera_ids == probe_cam)), person_ids),
            gallery=_one_per_identity(rng, np.flatnonzero(is_test & (camera_ids == gallery_cam)), person_ids)))
    return trials


def fixed_trial(dataset: ReidDataset) -> Trial:
    """Return the data set's own train/query/gallery split (Market-1501 protocol)."""
    if dataset.subsets is None:
        raise ValueError(f"dataset: layout {dataset.layout!r} has no fixed split")
    train = (dataset.subsets == "train") & (dataset.person_ids > 0)
    return Trial(train=np.flatnonzero(train), probe=np.flatnonzero(dataset.subsets == "query"),
                 gallery=np.flatnonzero(dataset.subsets == "gallery"))


def degrade(image: np.ndarray, level: float, size) -> np.ndarray:
    """Crop at ``size`` after a round trip through ``level`` percent of that resolution."""
    image = resample_crop(image, size)
    if level == 100:
        return image
    if not 0 < level < 100:
        raise ValueError(f"level: must be a percentage in (0, 100], got {level!r}")
    height, width = image.shape[:2]
    small = (max(1, round(width * level / 100)), max(1, round(height * level / 100)))
    shrunk = cv2.resize(image, small, interpolation=cv2.INTER_AREA)
    return cv2.resize(shrunk, (width, height), interpolation=cv2.INTER_LINEAR)


class FeatureCache:
    """Features of data set images per resolution level, each extracted at most once.

    Only requested rows are stored (sorted by data set index), so sweep levels that touch
    just the test images do not hold a full (N, dim) matrix each.
    """

    def __init__(self, dataset: ReidDataset, extractor, progress=None):
        self.dataset, self.extractor, self.progress = dataset, extractor, progress
        self._store: dict = {}  # level -> (sorted indices, their feature rows)
        self.seconds = 0.0

    def _extract(self, indices: np.ndarray, level: float) -> np.ndarray:
        rows = np.empty((indices.size, self.extractor.dim), np.float32)
        start = time.perf_counter()
        for begin in range(0, indices.size, _BATCH):
            batch = indices[begin:begin + _BATCH]
            crops = [degrade(image, level, self.extractor.input_size)
                     for image in self.dataset.load_images(batch)]
            rows[begin:begin + batch.size] = self.extractor(np.stack(crops))
            if self.progress is not None:
                self.progress(begin + batch.size, indices.size, f"{self.extractor.name} {level:g}%")
        self.seconds += time.perf_counter() - start
        return rows

    def get(self, indices, level: float = 100) -> np.ndarray:
        """Return the features of images ``indices`` degraded to ``level`` %, extracting only those not cached yet."""
        indices = np.asarray(indices, dtype=np.int64)
        known, rows = self._store.get(level, (np.empty(0, np.int64),
                                              np.empty((0, self.extractor.dim), np.float32)))
        todo = np.setdiff1d(indices, known)
        if todo.size:
            known = np.concatenate([known, todo])
            rows = np.concatenate([rows, self._extract(todo, level)])
            order = np.argsort(known)
            known, rows = known[order], rows[order]
            self._store[level] = (known, rows)
        return rows[np.searchsorted(known, indices)]


def parse_methods(methods) -> list:
    """Validate ``feature+metric`` names; returns (name, feature, metric) triples."""
    parsed = []
    for method in methods:
        feature, _, metric = method.partition("+")
        if feature not in FEATURES or metric not in METRICS:
            raise ValueError(f"methods: {method!r} is not feature+metric with feature in "
                             f"{list(FEATURES)} and metric in {list(METRICS)}")
        parsed.append((method, feature, metric))
    if not parsed:
        raise ValueError("methods: empty")
    return parsed


def summarise(values) -> dict:
    """Return the mean and standard deviation of ``values``."""
    values = np.asarray(values, dtype=np.float64)
    return {"mean": float(values.mean()), "std": float(values.std())}


def _scores(dist, dataset, trial):
    cmc, ap = cmc_and_ap(dist, dataset.person_ids[trial.probe], dataset.person_ids[trial.gallery],
                         dataset.camera_ids[trial.probe], dataset.camera_ids[trial.gallery])
    scores = {f"rank{r}": 100.0 * cmc[min(r, cmc.size) - 1] for r in RANKS}
    scores["mAP"] = 100.0 * float(ap.mean())
    return scores, 100.0 * cmc[:CMC_LENGTH]


def evaluate(dataset: ReidDataset, methods, trials, extractors: dict, levels=(100,),
             model=None, progress=None) -> dict:
    """Scores of every method over ``trials`` and resolution ``levels``.

    ``extractors`` maps feature name -> extractor. With ``model`` (a ``ReidModel``), methods
    ``<model feature>+xqda`` use it instead of training, so trials need no training indices.
    Returns ``{"methods": {m: {rank1.., mAP: {mean, std}, cmc: [...]}}, "sweep": {m: {level:
    {...}}}, "feature_seconds": {feature: s}}``; ``sweep`` only when more than one level.
    """
    parsed = parse_methods(methods)
    levels = [float(level) for level in levels]
    if not levels or levels[0] != 100:
        raise ValueError(f"levels: must start with 100, got {levels}")
    for name, feature, metric in parsed:
        if feature not in extractors:
            raise ValueError(f"extractors: no extractor for feature {feature!r} of method {name!r}")
        if metric == "xqda" and model is not None and model.feature_name != feature:
            raise ValueError(f"methods: {name!r} needs training but a {model.feature_name} model was given")
    caches = {f: FeatureCache(dataset, extractors[f], progress) for f in {p[1] for p in parsed}}
    test = np.unique(np.concatenate([np.r_[t.probe, t.gallery] for t in trials]))
    train = np.unique(np.concatenate([t.train for t in trials]))
    for cache in caches.values():  # extract up front so progress shows whole passes
        cache.get(np.union1d(test, train), 100)
        for level in levels[1:]:
            cache.get(test, level)

    per_level = {name: {level: [] for level in levels} for name, _, _ in parsed}
    curves = {name: [] for name, _, _ in parsed}
    for trial in trials:
        metrics = {}
        for name, feature, metric in parsed:
            if metric == "xqda" and feature not in metrics:
                if model is not None:
                    metrics[feature] = model.metric
                else:
                    cache = caches[feature]
                    metrics[feature] = XqdaModel().fit(cache.get(trial.train),
                                                       dataset.person_ids[trial.train])
        for level in levels:
            for name, feature, metric in parsed:
                P = caches[feature].get(trial.probe, level)
                G = caches[feature].get(trial.gallery, level)
                if metric == "xqda":
                    dist = metrics[feature].distance(P, G)
                elif metric == "euclidean":
                    dist = euclidean_distance(P, G)
                else:
                    dist = cosine_distance(P, G)
                scores, cmc = _scores(dist, dataset, trial)
                per_level[name][level].append(scores)
                if level == 100:
                    curves[name].append(cmc)

    def table(runs):
        return {key: summarise([run[key] for run in runs]) for key in runs[0]}

    result = {"methods": {}, "feature_seconds": {f: c.seconds for f, c in caches.items()}}
    for name, _, _ in parsed:
        result["methods"][name] = table(per_level[name][100])
        result["methods"][name]["cmc"] = np.mean(curves[name], axis=0).tolist()
    if len(levels) > 1:
        result["sweep"] = {name: {f"{level:g}": table(per_level[name][level]) for level in levels}
                           for name, _, _ in parsed}
    return result
