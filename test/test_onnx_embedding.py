"""ONNX re-id embedding as a feature type: generated models run in onnxruntime, pre-processing,
unit-length embeddings, cosine matching and XQDA on top, the model's identity checked by the
model file and the gallery, bad files refused."""
import json

import numpy as np
import pytest
from onnx import TensorProto, helper

from bifocal_reid_ros.cli import evaluate, train
from bifocal_reid_ros.onnx_session import OnnxModelError
from bifocal_reid_ros.reid.evaluation import parse_methods
from bifocal_reid_ros.reid.features import extract, make_extractor
from bifocal_reid_ros.reid.gallery import Gallery, GalleryError
from bifocal_reid_ros.reid.matcher import Matcher
from bifocal_reid_ros.reid.model_file import ReidModel, load_model, save_model
from bifocal_reid_ros.reid.xqda import XqdaModel
from onnx_models import _save, embedding_model, image_input
from test_reid_cli import fake_pku  # noqa: F401 (the fixture: a tiny PKU-layout data set)


def channel_mean_model(path, size=(8, 4), batch="N"):
    """Embedding = the mean of each input channel (N x 3)."""
    nodes = [helper.make_node("GlobalAveragePool", ["images"], ["pooled"]),
             helper.make_node("Flatten", ["pooled"], ["embedding"])]
    return _save(path, nodes, [image_input((batch, 3, *size))],
                 [helper.make_tensor_value_info("embedding", TensorProto.FLOAT, [batch, 3])])


def crops(n, size=(64, 32), seed=1):
    return np.random.default_rng(seed).integers(0, 256, size=(n, *size, 3), dtype=np.uint8)


def test_preprocessing_is_rgb_scaled_normalised_by_mean_and_std_and_embeddings_have_unit_length(tmp_path):
    mean, std = [0.1, 0.5, 0.9], [0.2, 0.25, 0.5]
    extractor = make_extractor("onnx", model=channel_mean_model(tmp_path / "mean.onnx"), mean=mean, std=std)
    assert extractor.name == "onnx" and extractor.dim == 3 and extractor.input_size == (8, 4)
    images = crops(5, (8, 4))
    expected = (images.reshape(5, -1, 3).mean(axis=1) / 255.0 - np.array(mean)) / np.array(std)
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    out = extractor(images)
    assert out.dtype == np.float32 and out.shape == (5, 3)
    assert out == pytest.approx(expected, abs=1e-5)
    # The ImageNet statistics are the default.
    assert make_extractor("onnx", model=str(tmp_path / "mean.onnx")).settings["mean"] == [0.485, 0.456, 0.406]


def test_a_static_batch_of_one_gives_the_embeddings_a_dynamic_batch_gives(tmp_path):
    dynamic = make_extractor("onnx", model=embedding_model(tmp_path / "dyn.onnx"))
    single = make_extractor("onnx", model=embedding_model(tmp_path / "one.onnx", batch=1))
    images = crops(3)
    assert single(images) == pytest.approx(dynamic(images), abs=1e-5)
    assert np.linalg.norm(dynamic(images), axis=1) == pytest.approx(np.ones(3), abs=1e-5)
    # Arbitrary-size crops are resampled to the model's input size.
    assert extract(dynamic, [crops(1, (100, 37))[0], crops(1, (20, 10))[0]]).shape == (2, 8)


def test_the_identity_is_the_file_hash_input_size_and_normalisation_not_the_path(tmp_path):
    path = embedding_model(tmp_path / "a.onnx")
    extractor = make_extractor("onnx", model=path)
    assert set(extractor.settings) == {"sha256", "input_size", "mean", "std"}
    assert extractor.settings["input_size"] == [64, 32] and len(extractor.settings["sha256"]) == 64
    moved = tmp_path / "elsewhere.onnx"
    moved.write_bytes((tmp_path / "a.onnx").read_bytes())
    assert make_extractor("onnx", model=str(moved), **extractor.settings).settings == extractor.settings
    with pytest.raises(OnnxModelError, match="another ONNX file"):
        make_extractor("onnx", model=embedding_model(tmp_path / "b.onnx", seed=7), **extractor.settings)


def test_cosine_matching_and_the_gallery_refusing_another_onnx_model(tmp_path):
    first = embedding_model(tmp_path / "first.onnx")
    matcher = Matcher.load("", "onnx", {"model": first})
    assert matcher.metric == "cosine" and matcher.dim == 8 and matcher.model_id.startswith("onnx+cosine:")
    assert make_extractor("onnx", model=first).settings["sha256"] in matcher.model_id
    people = crops(2)
    with Gallery.open(tmp_path / "g.db", matcher.model_id, matcher.dim) as gallery:
        gallery.enroll("alice", matcher.describe([people[0]]))
        gallery.enroll("bob", matcher.describe([people[1]]))
        ranking = matcher.rank(gallery, matcher.describe([people[1]]), 2)[0]
    assert ranking[0][0] == "bob" and ranking[0][1] == pytest.approx(0.0, abs=1e-5)
    assert 0.0 < ranking[1][1] <= 2.0
    other = Matcher.load("", "onnx", {"model": embedding_model(tmp_path / "second.onnx", seed=3)})
    assert other.dim == matcher.dim  # same shape, another model: only the identity tells them apart
    with pytest.raises(GalleryError, match="was made for model_id"):
        Gallery.open(tmp_path / "g.db", other.model_id, other.dim)
    wider = Matcher.load("", "onnx", {"model": embedding_model(tmp_path / "first.onnx"), "mean": [0.5] * 3})
    with pytest.raises(GalleryError, match="was made for model_id"):
        Gallery.open(tmp_path / "g.db", wider.model_id, wider.dim)


def test_xqda_on_onnx_embeddings_is_stored_with_the_model_identity_and_checked(tmp_path):
    onnx_path = embedding_model(tmp_path / "net.onnx", dim=6)
    extractor = make_extractor("onnx", model=onnx_path)
    rng = np.random.default_rng(0)
    base = crops(4)
    images = np.clip(base[np.repeat(np.arange(4), 5)].astype(int) + rng.integers(-20, 21, (20, 64, 32, 3)), 0, 255)
    metric = XqdaModel().fit(extractor(images.astype(np.uint8)), np.repeat(np.arange(4), 5))
    save_model(tmp_path / "model.npz", ReidModel("onnx", extractor.settings, extractor.input_size, metric))
    stored = load_model(tmp_path / "model.npz")
    assert stored.feature_settings["sha256"] == extractor.settings["sha256"] and stored.feature_dim == 6
    matcher = Matcher.load(str(tmp_path / "model.npz"), "lomo", {"model": onnx_path})
    assert matcher.model_id.startswith("onnx+xqda:sha256:") and matcher.describe([base[0]]).shape[0] == 1
    with pytest.raises(OnnxModelError, match="another ONNX file"):
        other = embedding_model(tmp_path / "x.onnx", dim=6, seed=5)
        Matcher.load(str(tmp_path / "model.npz"), "lomo", {"model": other})
    with pytest.raises(ValueError, match="trained on an ONNX embedding: give that ONNX file"):
        Matcher.load(str(tmp_path / "model.npz"))


def test_onnx_is_a_feature_of_the_evaluation_methods():
    assert [f for _, f, _ in parse_methods(["onnx+cosine", "onnx+xqda"])] == ["onnx", "onnx"]


def test_bad_embedding_models_are_refused_with_the_problem_named(tmp_path):
    with pytest.raises(OnnxModelError, match="does not exist"):
        make_extractor("onnx", model=str(tmp_path / "absent.onnx"))
    (tmp_path / "junk.onnx").write_bytes(b"\x00\x01 not protobuf")
    with pytest.raises(OnnxModelError, match="not a valid ONNX file"):
        make_extractor("onnx", model=str(tmp_path / "junk.onnx"))
    with pytest.raises(OnnxModelError, match="has 4 channels"):
        nodes = [helper.make_node("GlobalAveragePool", ["images"], ["pooled"]),
                 helper.make_node("Flatten", ["pooled"], ["embedding"])]
        make_extractor("onnx", model=_save(tmp_path / "rgba.onnx", nodes, [image_input(("N", 4, 8, 4))],
                                           [helper.make_tensor_value_info("embedding", TensorProto.FLOAT, ["N", 4])]))
    # A feature map, not an embedding: N x 3 x H x W comes out.
    nodes = [helper.make_node("Relu", ["images"], ["embedding"])]
    path = _save(tmp_path / "map.onnx", nodes, [image_input(("N", 3, 8, 4))],
                 [helper.make_tensor_value_info("embedding", TensorProto.FLOAT, ["N", 3, 8, 4])])
    with pytest.raises(OnnxModelError, match=r"output shape \[1, 3, 8, 4\] .* is not one embedding per crop"):
        make_extractor("onnx", model=path)
    with pytest.raises(OnnxModelError, match="dynamic input size"):
        make_extractor("onnx", model=channel_mean_model(tmp_path / "dyn.onnx", size=("H", "W")))
    assert make_extractor("onnx", model=str(tmp_path / "dyn.onnx"), input_size=[16, 8]).input_size == (16, 8)
    with pytest.raises(ValueError, match="mean must have 3 entries"):
        make_extractor("onnx", model=str(tmp_path / "dyn.onnx"), input_size=[16, 8], mean=[0.5, 0.5])


def test_train_and_eval_clis_take_the_onnx_feature(fake_pku, tmp_path, capsys):  # noqa: F811 (the fixture)
    net = embedding_model(tmp_path / "net.onnx", dim=6)
    assert train.main([str(fake_pku), "--feature", "onnx", "--onnx-model", net, "-o", str(tmp_path / "m.npz")]) == 0
    stored = load_model(tmp_path / "m.npz")
    assert stored.feature_name == "onnx" and stored.feature_dim == 6
    assert stored.feature_settings == make_extractor("onnx", model=net).settings
    capsys.readouterr()
    assert evaluate.main([str(fake_pku), "--model", str(tmp_path / "m.npz"), "--onnx-model", net,
                          "--format", "json"]) == 0
    assert set(json.loads(capsys.readouterr().out)["methods"]) == {"onnx+xqda", "onnx+euclidean"}
    assert evaluate.main([str(fake_pku), "--methods", "onnx+cosine", "--onnx-model", net, "--trials", "1"]) == 0
    assert "| onnx+cosine |" in capsys.readouterr().out
    other = embedding_model(tmp_path / "other.onnx", dim=6, seed=9)
    assert evaluate.main([str(fake_pku), "--model", str(tmp_path / "m.npz"), "--onnx-model", other]) == 1
    assert "another ONNX file" in capsys.readouterr().err
