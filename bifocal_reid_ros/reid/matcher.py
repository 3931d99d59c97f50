"""A feature extractor bound to a distance, without ROS: crops -> descriptors -> gallery ranking.

With a trained model file (from ``bifocal_train``) descriptors are XQDA embeddings compared by
squared Euclidean distance (the XQDA distance); without one they are the raw features (``lomo``
or ``gog``) compared by plain Euclidean distance, or the unit-length embeddings of an ONNX model
(``onnx``) compared by cosine distance. The gallery's model id names exactly that choice (for
ONNX: the file's hash, input size and normalisation), so a gallery filled with one matcher is
never matched with another.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bifocal_reid_ros.onnx_session import file_sha256
from bifocal_reid_ros.reid.features import extract, make_extractor
from bifocal_reid_ros.reid.model_file import load_model
from bifocal_reid_ros.reid.xqda import cosine_distance, euclidean_distance


@dataclass
class Matcher:
    """Feature extractor + optional trained metric: crops -> descriptors -> gallery ranking."""

    extractor: object
    model: object = None  # ReidModel or None for plain features
    model_id: str = field(default="")
    metric: str = "euclidean"  # without a model: euclidean, or cosine for ONNX embeddings

    @classmethod
    def load(cls, model_path: str = "", feature: str = "lomo", onnx: dict | None = None) -> Matcher:
        """Return the matcher of a model file, or (empty path) of the plain ``feature`` with its default settings.

        ``onnx``: the ONNX embedding's file and settings (``make_extractor("onnx", **onnx)``);
        with a model file of an ONNX feature only its ``model`` (the file) is taken.
        """
        onnx = onnx or {}
        if not model_path:
            extractor = make_extractor(feature, **(onnx if feature == "onnx" else {}))
            settings = json.dumps(extractor.settings, sort_keys=True)
            metric = "cosine" if feature == "onnx" else "euclidean"
            return cls(extractor, None, f"{extractor.name}+{metric}:{settings}", metric)
        path = Path(model_path).expanduser()
        model = load_model(path)
        located = {}
        if model.feature_name == "onnx":
            if not onnx.get("model"):
                raise ValueError(f"model file {str(path)!r} was trained on an ONNX embedding: give that ONNX file "
                                 "(onnx.model)")
            located = {"model": onnx["model"]}
        extractor = make_extractor(model.feature_name, **model.feature_settings, **located)
        model.check_extractor(extractor)
        # The file's content names the metric: a retrained file at the same path is another model.
        return cls(extractor, model, f"{model.feature_name}+xqda:sha256:{file_sha256(path)}")

    @property
    def dim(self) -> int:
        """Return the descriptor length."""
        return self.extractor.dim if self.model is None else self.model.embedding_dim

    @property
    def input_size(self) -> tuple:
        """Return the extractor's crop size (height, width)."""
        return tuple(self.extractor.input_size)

    def describe(self, crops) -> np.ndarray:
        """Arbitrary-size RGB crops -> (N, dim) float32 descriptors, extracted in one batch."""
        features = extract(self.extractor, crops)
        return features.astype(np.float32) if self.model is None else self.model.embed(features)

    def distance(self, probes, samples) -> np.ndarray:
        """Return the (probes, samples) distance matrix of this matcher's metric."""
        if self.model is not None:
            return self.model.distance(probes, samples)
        return (cosine_distance if self.metric == "cosine" else euclidean_distance)(probes, samples)

    def rank(self, gallery, descriptors, top_k: int):
        """Per descriptor row, up to ``top_k`` (person_id, distance) nearest first."""
        return gallery.match(descriptors, self.distance, top_k)
