"""Accuracy metrics on hand-made maps and the bifocal_stereo_eval CLI."""
import json

import cv2
import numpy as np
import pytest

from bifocal_reid_ros.cli import stereo_eval
from bifocal_reid_ros.stereo.synthetic import synthetic_pair
from bifocal_reid_ros.stereo.evaluation import bad_n, density, evaluate, mae


def test_metrics_on_a_hand_made_pair():
    gt = np.array([[10, 10, 10, 10, 10], [10, 10, 10, 10, np.nan]], np.float32)
    d = np.array([[10, 11, 11.5, 13, -1], [15, 10, 10, 10, 99]], np.float32)
    # 9 known pixels; errors 0, 1, 1.5, 3, invalid, 5, 0, 0, 0 (the last pixel has no gt)
    assert bad_n(d, gt, 1) == pytest.approx(100 * 4 / 9)
    assert bad_n(d, gt, 2) == pytest.approx(100 * 3 / 9)
    assert bad_n(d, gt, 4) == pytest.approx(100 * 2 / 9)
    assert mae(d, gt) == pytest.approx((0 + 1 + 1.5 + 3 + 5) / 8)
    assert density(d, gt) == pytest.approx(100 * 8 / 9)
    assert set(evaluate(d, gt)) == {"bad1", "bad2", "bad4", "mae", "density"}
    with pytest.raises(ValueError, match="shape"):
        bad_n(d[:, :3], gt, 1)


@pytest.fixture
def pair_files(tmp_path):
    left, right = synthetic_pair(160, 100, 8)
    gt = np.full(left.shape, 8 * 4, np.uint8)
    gt[:, :12] = 0  # unknown where the right view does not see the scene
    for name, img in (("l.png", left), ("r.png", right), ("gt.png", gt)):
        cv2.imwrite(str(tmp_path / name), img)
    return [str(tmp_path / n) for n in ("l.png", "r.png", "gt.png")]


def test_cli_json_keys(pair_files, capsys):
    assert stereo_eval.main([*pair_files, "--gt-scale", "4", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"bad1", "bad2", "bad4", "mae", "density", "seconds"}
    assert out["bad1"] < 2.0 and out["density"] > 99.0


def test_cli_baseline_and_table(pair_files, capsys):
    assert stereo_eval.main([*pair_files, "--gt-scale", "4", "--baseline-opencv", "--sgbm-mode", "hh"]) == 0
    out = capsys.readouterr().out
    assert "| sgm |" in out and "| opencv_textbook |" in out


def test_cli_errors(pair_files, tmp_path, capsys):
    assert stereo_eval.main([str(tmp_path / "missing.png"), *pair_files[1:]]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "missing.png" in err and "\n" not in err
    assert stereo_eval.main([*pair_files, "--disparity-range", "40"]) == 1
    assert "multiple of 16" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        stereo_eval.main(pair_files[:2])
    assert exc.value.code == 2
