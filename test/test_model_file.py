"""Model file: round trip, matching by embeddings, refusal of mismatched extractors/versions."""
from dataclasses import dataclass, field

import numpy as np
import pytest

from bifocal_reid_ros.reid.model_file import ReidModel, load_model, save_model
from bifocal_reid_ros.reid.xqda import XqdaModel


@dataclass
class FakeExtractor:
    name: str = "lomo"
    settings: dict = field(default_factory=lambda: {"bins": 8, "scales": [3, 5]})
    dim: int = 12
    input_size: tuple = (128, 48)


def trained_model():
    rng = np.random.default_rng(0)
    labels = np.repeat(np.arange(15), 3)
    X = rng.normal(size=(45, 12)) + rng.normal(size=(15, 12))[labels] * 2
    metric = XqdaModel().fit(X, labels)
    model = ReidModel("lomo", {"bins": 8, "scales": (3, 5)}, (128, 48), metric,
                      {"dataset": "fake", "n_ids": 15, "n_images": 45, "seed": 0})
    return model, X


def rewrite(path, **changes):
    with np.load(path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    arrays.update(changes)
    with open(path, "wb") as stream:
        np.savez(stream, **arrays)


def test_round_trip_preserves_metric_and_description(tmp_path):
    model, X = trained_model()
    path = tmp_path / "model.npz"
    save_model(path, model)
    loaded = load_model(path, expect_extractor=FakeExtractor())
    assert loaded.feature_name == "lomo"
    assert loaded.feature_settings == {"bins": 8, "scales": [3, 5]}
    assert loaded.input_size == (128, 48)
    assert loaded.training == model.training
    np.testing.assert_array_equal(loaded.metric.W, model.metric.W)
    np.testing.assert_array_equal(loaded.metric.M, model.metric.M)
    np.testing.assert_array_equal(loaded.metric.mean, model.metric.mean)


def test_embedding_distance_equals_the_xqda_distance(tmp_path):
    model, X = trained_model()
    save_model(tmp_path / "m.npz", model)
    loaded = load_model(tmp_path / "m.npz")
    emb = loaded.embed(X)
    assert emb.shape == (45, model.metric.subspace_dim) and emb.dtype == np.float32
    np.testing.assert_allclose(loaded.distance(emb[:5], emb[5:]), model.metric.distance(X[:5], X[5:]),
                               rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="features"):
        loaded.embed(X[:, :11])


@pytest.mark.parametrize("change, field_name", [
    ({"settings": {"bins": 16, "scales": [3, 5]}}, "feature_settings"),
    ({"dim": 13}, "feature_dim"),
    ({"name": "gog"}, "feature_name"),
    ({"input_size": (64, 24)}, "input_size"),
])
def test_mismatched_extractor_is_refused(tmp_path, change, field_name):
    model, _ = trained_model()
    save_model(tmp_path / "m.npz", model)
    with pytest.raises(ValueError, match=field_name):
        load_model(tmp_path / "m.npz", expect_extractor=FakeExtractor(**change))


def test_unknown_version_missing_field_and_non_psd_kernel_are_refused(tmp_path):
    model, _ = trained_model()
    path = tmp_path / "m.npz"
    save_model(path, model)
    rewrite(path, format_version=np.int64(99))
    with pytest.raises(ValueError, match="format_version: expected 1, found 99"):
        load_model(path)

    save_model(path, model)
    with np.load(path) as data:
        arrays = {name: data[name] for name in data.files if name != "W"}
    with open(path, "wb") as stream:
        np.savez(stream, **arrays)
    with pytest.raises(ValueError, match="W"):
        load_model(path)

    save_model(path, model)
    M = model.metric.M.copy()
    M[0, 0] = -1.0
    rewrite(path, M=M)
    with pytest.raises(ValueError, match="positive semi-definite"):
        load_model(path)


def test_missing_or_foreign_file_is_refused(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_model(tmp_path / "absent.npz")
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(ValueError, match="not a model file"):
        load_model(tmp_path / "text.npz")
