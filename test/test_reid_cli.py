"""bifocal_train / bifocal_eval on a tiny synthetic PKU-layout data set."""
import json

import cv2
import numpy as np
import pytest

from bifocal_reid_ros.cli import evaluate, train


@pytest.fixture(scope="module")
def fake_pku(tmp_path_factory):
    """8 people in two flat colours (shirt, trousers) with pixel noise, 2 cameras x 2 views."""
    root = tmp_path_factory.mktemp("pku")
    rng = np.random.default_rng(0)
    for pid in range(1, 9):
        shirt, trousers = rng.integers(0, 256, size=(2, 3))
        for cam in (1, 2):
            for view in (1, 2):
                image = np.empty((128, 48, 3), np.int64)
                image[:64], image[64:] = shirt, trousers
                image = np.clip(image + rng.integers(-20, 21, image.shape), 0, 255).astype(np.uint8)
                folder = root / f"{pid:03d}"
                folder.mkdir(exist_ok=True)
                cv2.imwrite(str(folder / f"{cam:02d}_{view}.png"), image)
    return root


def test_eval_json_has_every_score_per_method_and_level(fake_pku, tmp_path, capsys):
    rc = evaluate.main([str(fake_pku), "--methods", "lomo+xqda", "lomo+euclidean", "--trials", "2",
                        "--sweep", "--format", "json", "--plots", str(tmp_path / "plots")])
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["methods"]) == {"lomo+xqda", "lomo+euclidean"}
    for scores in report["methods"].values():
        for key in ("rank1", "rank5", "rank10", "rank20", "mAP"):
            assert set(scores[key]) == {"mean", "std"} and 0 <= scores[key]["mean"] <= 100
    assert list(report["sweep"]["lomo+xqda"]) == ["100", "95", "90", "75", "50", "25"]
    # Two flat colours per person are separable at every level: at most one miss in the 2 x 4
    # probes (87.5 %); chance is 25 %, and rank-20 would be 100 % whatever the ranking (4 test ids).
    for method in ("lomo+xqda", "lomo+euclidean"):
        for level in ("100", "50", "25"):
            scores = report["sweep"][method][level]
            assert scores["rank1"]["mean"] >= 87.5 and scores["mAP"]["mean"] >= 90.0, (method, level)
    assert report["protocol"]["trials"] == 2
    assert (tmp_path / "plots" / "cmc.png").stat().st_size > 0
    assert (tmp_path / "plots" / "sweep.png").stat().st_size > 0


def test_markdown_table(fake_pku, capsys):
    assert evaluate.main([str(fake_pku), "--methods", "lomo+cosine", "--trials", "1"]) == 0
    out = capsys.readouterr().out
    assert "| method | rank-1 | rank-5 | rank-10 | rank-20 | mAP |" in out
    assert "| lomo+cosine |" in out


def test_trained_model_evaluates_every_identity(fake_pku, tmp_path, capsys):
    model = tmp_path / "lomo.npz"
    assert train.main([str(fake_pku), "--feature", "lomo", "-o", str(model), "--ids", "0.5"]) == 0
    assert "4 ids, 16 images" in capsys.readouterr().out
    assert evaluate.main([str(fake_pku), "--model", str(model), "--trials", "2", "--format", "json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["methods"]) == {"lomo+xqda", "lomo+euclidean"}
    assert "8 test" in report["protocol"]["description"]
    assert report["protocol"]["model"]["n_ids"] == 4

    assert evaluate.main([str(fake_pku), "--model", str(model), "--methods", "gog+xqda"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "gog+xqda" in err and "\n" not in err


@pytest.mark.parametrize("argv, message", [
    (["{missing}"], "does not exist"),
    (["{data}", "--layout", "viper"], "viper"),
    (["{data}", "--methods", "lomo+svm"], "lomo+svm"),
    (["{data}", "--model", "{missing}"], "does not exist"),
])
def test_user_errors_are_one_line(fake_pku, tmp_path, capsys, argv, message):
    argv = [a.format(missing=tmp_path / "nope", data=fake_pku) for a in argv]
    assert evaluate.main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and message in err and "\n" not in err


def test_train_rejects_a_missing_data_set(tmp_path, capsys):
    assert train.main([str(tmp_path / "nope"), "--feature", "lomo", "-o", str(tmp_path / "m.npz")]) == 1
    assert capsys.readouterr().err.startswith("error: path:")


def test_market_fixed_split_drops_same_camera_copies_of_the_query(tmp_path, capsys):
    rng = np.random.default_rng(1)

    def person():
        return rng.integers(0, 256, size=(128, 64, 3)).astype(np.uint8)

    folders = {name: tmp_path / name for name in ("bounding_box_train", "query", "bounding_box_test")}
    for folder in folders.values():
        folder.mkdir()
    for pid in range(1, 5):
        for cam in (1, 2):
            for k in range(2):
                cv2.imwrite(str(folders["bounding_box_train"] / f"{pid:04d}_c{cam}s1_{k:06d}_00.jpg"), person())
    for pid in range(5, 9):
        query = person()
        cv2.imwrite(str(folders["query"] / f"{pid:04d}_c1s1_000001_00.jpg"), query)
        # Same id, same camera, identical pixels: junk, or rank-1 would be 100 %.
        cv2.imwrite(str(folders["bounding_box_test"] / f"{pid:04d}_c1s1_000002_00.jpg"), query)
        cv2.imwrite(str(folders["bounding_box_test"] / f"{pid:04d}_c2s1_000003_00.jpg"), person())
    cv2.imwrite(str(folders["bounding_box_test"] / "0000_c2s1_000004_00.jpg"), person())
    cv2.imwrite(str(folders["bounding_box_test"] / "-1_c2s1_000005_00.jpg"), person())
    assert evaluate.main([str(tmp_path), "--methods", "lomo+euclidean", "--format", "json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["dataset"]["layout"] == "market" and report["protocol"]["trials"] == 1
    assert "4 queries, 10 gallery" in report["protocol"]["description"]
    assert report["methods"]["lomo+euclidean"]["rank1"]["mean"] < 100.0
