"""Identities of the experiments: a seeded train/test split, the trained metric, the gallery.

With a PKU-layout data set each identity is rendered with its camera-02 images and enrolled
with its camera-01 images (cross-camera). Without one, procedural people stand in: each is
rendered with its procedural texture and enrolled with copies of it under a different,
random colour response and blur (a crude second camera; the numbers are then only a check
of the pipeline, not re-id figures). XQDA is trained on the train identities' enrolled and
rendered images, never on a test identity. The gallery holds every enrolled image of the
test identities; a person's distance is the smallest over its images (as the reid node's
gallery matches). Gallery heights are drawn from N(1.75 m, 0.07 m): PKU has no heights.

Fine-detail identities (``fine_detail_identities``, experiments 2 and 3): procedural people
whose identity lies in patterns finer than the dewarped fisheye resolves (sim/textures.py
``fine_detail_appearance``), each with a fixed stature from N(1.75 m, 0.07 m), enrolled from
the simulator (``distance.enrol_rendered``).
A ``ReidSetup`` may add ``distractors``: identities enrolled in the gallery that are never
probed nor trained on (the 316 gallery).
"""
from __future__ import annotations

from dataclasses import dataclass
import cv2
import numpy as np

from ..reid.features import extract, make_extractor
from ..reid.xqda import XqdaModel, squared_euclidean
from ..sim.textures import (Appearance, dataset_appearance, dataset_identities,
                            fine_detail_appearance, gallery_images, procedural_appearance)

MU_HEIGHT_M, SIGMA_HEIGHT_M = 1.75, 0.07
PROCEDURAL_PEOPLE = 40
_PROCEDURAL_GALLERY_IMAGES = 4


@dataclass(frozen=True)
class Identity:
    """One identity of the experiments: id, what is rendered, and its gallery images."""

    person_id: str
    appearance: Appearance       # what is rendered
    enrolled: tuple              # gallery images (RGB uint8)
    height_m: float | None = None  # fixed stature; None: drawn per ReidSetup
    training: tuple | None = None  # other-camera images for training; None: the appearance's images
    gallery_height: tuple | None = None  # (height, sigma) [m] measured at enrolment; None: height_m or drawn


def _second_camera(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    gain = rng.uniform(0.75, 1.25, 3)
    blurred = cv2.GaussianBlur(image.astype(np.float32), (0, 0), rng.uniform(0.5, 1.2))
    return np.clip(blurred * gain, 0, 255).astype(np.uint8)


def fine_detail_identities(count: int, seed: int, first: int = 0) -> list[Identity]:
    """Fine-detail identities ``first`` .. ``first + count - 1`` of ``seed`` (ids ``f<index>``), not enrolled yet.

    Identity k depends on (seed, k) only, so a pool and its distractors never share one;
    ``distance.enrol_rendered`` gives them their gallery images, training images and height.
    """
    people = []
    for k in range(first, first + count):
        rng = np.random.default_rng([seed, 7919, k])
        look = fine_detail_appearance(rng)
        people.append(Identity(f"f{k:03d}", look, (), float(rng.normal(MU_HEIGHT_M, SIGMA_HEIGHT_M))))
    return people


def load_identities(dataset_dir, seed: int) -> list[Identity]:
    """Every identity of the PKU-layout ``dataset_dir``, or procedural people when it is None."""
    if dataset_dir is not None:
        return [Identity(pid, dataset_appearance(dataset_dir, pid), tuple(gallery_images(dataset_dir, pid)))
                for pid in dataset_identities(dataset_dir)]
    return procedural_identities(PROCEDURAL_PEOPLE, seed)


def procedural_identities(count: int, seed: int) -> list[Identity]:
    """``count`` procedural people (ids ``p<index>``), enrolled with second-camera copies of their texture."""
    people = []
    for i in range(count):
        rng = np.random.default_rng([seed, i])
        look = procedural_appearance(rng)
        people.append(Identity(f"p{i:03d}", look, tuple(_second_camera(look.images[0], rng)
                                                        for _ in range(_PROCEDURAL_GALLERY_IMAGES))))
    return people


class ReidSetup:
    """The metric trained on the train identities and the gallery of the test identities (and distractors)."""

    def __init__(self, identities: list[Identity], seed: int, feature: str = "lomo", test_ids: int | None = None,
                 distractors=()):
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(identities))
        n_test = len(identities) // 2 if test_ids is None else test_ids
        if not 2 <= n_test <= len(identities) - 2:
            raise ValueError(f"test_ids: need 2 .. {len(identities) - 2} test identities, got {n_test}")
        self.test = [identities[i] for i in sorted(order[:n_test])]
        self.train = [identities[i] for i in sorted(order[n_test:])]
        self.extractor = make_extractor(feature)
        images, labels = [], []
        for k, person in enumerate(self.train):
            group = list(person.enrolled) + list(person.appearance.images if person.training is None
                                                 else person.training)
            images += group
            labels += [k] * len(group)
        self.metric = XqdaModel().fit(extract(self.extractor, images), np.array(labels))
        self.gallery = self.test + list(distractors)
        if len({p.person_id for p in self.gallery}) != len(self.gallery):
            raise ValueError("distractors: a distractor shares an id with an identity")
        gallery = [(k, img) for k, p in enumerate(self.gallery) for img in p.enrolled]
        self._owner = np.array([k for k, _ in gallery])
        self._gallery = self.metric.embed(extract(self.extractor, [img for _, img in gallery]))
        self._starts = np.flatnonzero(np.r_[True, np.diff(self._owner) != 0])
        drawn = rng.normal(MU_HEIGHT_M, SIGMA_HEIGHT_M, len(self.gallery))
        self.heights = {p.person_id: p.gallery_height if p.gallery_height is not None else
                        float(h if p.height_m is None else p.height_m) for p, h in zip(self.gallery, drawn)}

    @property
    def feature(self) -> str:
        """Return the name of the feature extractor."""
        return self.extractor.name

    def rankings(self, crops) -> list[tuple]:
        """Per crop, the gallery identities' (person_id, distance) best first."""
        probes = self.metric.embed(extract(self.extractor, crops))
        dist = squared_euclidean(probes, self._gallery)
        per_person = np.minimum.reduceat(dist, self._starts, axis=1)
        ids = [p.person_id for p in self.gallery]
        return [tuple(sorted(zip(ids, row.tolist()), key=lambda item: (item[1], item[0]))) for row in per_person]
