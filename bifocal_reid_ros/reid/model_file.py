"""The trained re-id model file: feature description + XQDA metric in one pickle-free ``.npz``.

A model is only meaningful with the exact feature it was trained on, so the file carries the
extractor name, its settings (JSON), input size and dimension, and ``load_model`` refuses an
extractor that differs in any of them.

Matching: the XQDA kernel M is positive semi-definite by construction (see ``xqda``), and is
factored once at load, so ``embed`` maps features to compact vectors whose squared Euclidean
distance is the XQDA distance. A gallery stores embeddings; matching a probe against 100 000
of them is one (1, r) x (r, 100 000) product. A file whose M is not PSD is refused.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bifocal_reid_ros.reid.xqda import XqdaModel, squared_euclidean

FORMAT_VERSION = 1
_FIELDS = ("format_version", "feature_name", "feature_settings", "input_size", "feature_dim",
           "mean", "W", "M", "lambda", "training")


@dataclass
class ReidModel:
    """An XQDA metric bound to the feature extractor description it was trained with.

    ``training``: JSON-native description of the training set, e.g. ``{"dataset": name,
    "n_ids": 31, "n_images": 496, "seed": 0}``.
    """

    feature_name: str
    feature_settings: dict
    input_size: tuple
    metric: XqdaModel
    training: dict = field(default_factory=dict)

    @property
    def feature_dim(self) -> int:
        """Return the feature dimension the metric takes."""
        return self.metric.dim

    @property
    def embedding_dim(self) -> int:
        """Return the dimension of the metric's subspace (the stored descriptors)."""
        return self.metric.subspace_dim

    def embed(self, features) -> np.ndarray:
        """(N, feature_dim) raw features -> (N, embedding_dim) float32 matching vectors."""
        features = np.asarray(features)
        if features.ndim != 2 or features.shape[1] != self.feature_dim:
            raise ValueError(f"features: expected shape (N, {self.feature_dim}), got {features.shape}")
        return self.metric.embed(features).astype(np.float32)

    def distance(self, probe_emb, gallery_emb) -> np.ndarray:
        """(P, G) XQDA distances between embeddings (squared Euclidean)."""
        return squared_euclidean(probe_emb, gallery_emb)

    def check_extractor(self, extractor) -> None:
        """Raise ValueError naming the first field where ``extractor`` differs from training."""
        checks = (("feature_name", self.feature_name, extractor.name),
                  ("feature_settings", _canonical(self.feature_settings), _canonical(extractor.settings)),
                  ("input_size", tuple(self.input_size), tuple(int(v) for v in extractor.input_size)),
                  ("feature_dim", self.feature_dim, int(extractor.dim)))
        for name, expected, found in checks:
            if expected != found:
                raise ValueError(f"{name}: model was trained with {expected!r}, extractor has {found!r}")


def _canonical(settings: dict) -> dict:
    # JSON round trip makes tuples/lists and numpy scalars compare equal to stored values.
    return json.loads(json.dumps(settings, sort_keys=True, default=_json_scalar))


def _json_scalar(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {value!r}")


def save_model(path, model: ReidModel) -> None:
    """Write ``model`` as an .npz model file at ``path``."""
    path = Path(path)
    with path.open("wb") as stream:  # a file object keeps numpy from appending ".npz"
        np.savez(stream,
                 format_version=np.int64(FORMAT_VERSION),
                 feature_name=np.str_(model.feature_name),
                 feature_settings=np.str_(json.dumps(_canonical(model.feature_settings), sort_keys=True)),
                 input_size=np.asarray(model.input_size, dtype=np.int64),
                 feature_dim=np.int64(model.feature_dim),
                 mean=model.metric.mean, W=model.metric.W, M=model.metric.M,
                 **{"lambda": np.float64(model.metric.lambda_)},
                 training=np.str_(json.dumps(_canonical(model.training), sort_keys=True)))


def load_model(path, expect_extractor=None) -> ReidModel:
    """Read a model file; with ``expect_extractor`` also check it matches the model's feature."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"path: model file {str(path)!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"path: {str(path)!r} is not a model file ({exc})") from None
    missing = [name for name in _FIELDS if name not in arrays]
    if missing:
        raise ValueError(f"{missing[0]}: field missing from model file {str(path)!r}")
    version = int(arrays["format_version"])
    if version != FORMAT_VERSION:
        raise ValueError(f"format_version: expected {FORMAT_VERSION}, found {version}")
    metric = XqdaModel.from_arrays(arrays["mean"], arrays["W"], arrays["M"], float(arrays["lambda"]))
    stored_dim = int(arrays["feature_dim"])
    if stored_dim != metric.dim:
        raise ValueError(f"feature_dim: stored {stored_dim} but the projection has {metric.dim} rows")
    model = ReidModel(feature_name=str(arrays["feature_name"]),
                      feature_settings=json.loads(str(arrays["feature_settings"])),
                      input_size=tuple(int(v) for v in arrays["input_size"]),
                      metric=metric,
                      training=json.loads(str(arrays["training"])))
    if expect_extractor is not None:
        model.check_extractor(expect_extractor)
    return model
