"""Detector evaluation (matching, ignored people, AP) on hand-made boxes, and the bifocal_detect /
bifocal_detect_eval command lines."""
import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from bifocal_reid_ros.perception.detection import Detection
from bifocal_reid_ros.perception.detection_eval import average_precision, match_frame, truth_box

BANDS = [(0.0, 10.0), (10.0, 20.0)]


def test_matching_counts_hits_duplicates_and_ignores_hidden_people():
    truths = [truth_box((100, 100, 40, 100), 5.0, 1.0, 640, 480),     # counted, near band
              truth_box((300, 100, 20, 50), 15.0, 1.0, 640, 480),     # counted, far band
              truth_box((500, 100, 40, 100), 5.0, 0.3, 640, 480)]     # 30 % visible: ignored
    assert [t.counted for t in truths] == [True, True, False]
    detections = [Detection((102, 100, 40, 100), 0.9),   # hit on the first
                  Detection((98, 102, 40, 100), 0.8),    # duplicate of the first: false alarm
                  Detection((500, 100, 40, 100), 0.7),   # on the ignored person: not judged
                  Detection((400, 300, 50, 50), 0.6)]    # nothing there: false alarm, band by its size
    near, far = match_frame(detections, truths, BANDS, focal_px=500.0)
    assert (near.truths, far.truths) == (1, 1)
    assert near.hits == [True, False] and near.scores == [0.9, 0.8]
    # 50 px tall: a 1.75 m person at 500 * 1.75 / 50 = 17.5 m -> the far band.
    assert far.hits == [False] and far.scores == [0.6]
    assert near.summary()["recall"] == 1.0 and near.summary()["precision"] == 0.5
    assert far.summary()["recall"] == 0.0


def test_a_person_cut_by_the_border_is_ignored():
    assert not truth_box((0, 100, 40, 100), 5.0, 1.0, 640, 480).counted
    assert not truth_box((100, 100, 10, 20), 5.0, 1.0, 640, 480).counted   # below 24 px


def test_average_precision_by_hand():
    # Ranked: hit, miss, hit with 2 people: precision 1 at recall 0.5, 2/3 at recall 1.
    assert average_precision([0.9, 0.8, 0.7], [True, False, True], 2) == pytest.approx(0.5 * 1 + 0.5 * 2 / 3)
    assert average_precision([], [], 3) == 0.0
    assert average_precision([0.5], [False], 0) is None


def run(*args):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=600)


def test_bifocal_detect_writes_json_and_annotated_frames(tmp_path, shared_data):
    capture = cv2.VideoCapture(str(shared_data / "video" / "vtest.avi"))
    for i in range(2):
        ok, frame = capture.read()
        assert ok
        cv2.imwrite(str(tmp_path / f"f{i}.png"), frame)
    capture.release()
    out = run("bifocal_reid_ros.cli.detect", str(tmp_path), "--format", "json", "--draw", str(tmp_path / "drawn"))
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert [f["frame"] for f in result["frames"]] == [0, 1]
    # The first frames of vtest.avi show three walking people.
    assert all(2 <= len(f["boxes"]) <= 6 and len(f["scores"]) == len(f["boxes"]) for f in result["frames"])
    assert all(len(b) == 4 and b[2] > 0 and b[3] > 2 * b[2] for f in result["frames"] for b in f["boxes"])
    assert sorted(p.name for p in (tmp_path / "drawn").iterdir()) == ["frame_000000.png", "frame_000001.png"]


def test_bifocal_detect_refuses_a_missing_source(tmp_path):
    out = run("bifocal_reid_ros.cli.detect", str(tmp_path / "nothing.avi"))
    assert out.returncode == 1 and "does not exist" in out.stderr


def test_bifocal_detect_eval_refuses_a_bad_scenario(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("rig: {file: default}\n")
    out = run("bifocal_reid_ros.cli.detect_eval", str(bad), "--backend", "groundtruth", "--out", str(tmp_path / "o"))
    assert out.returncode == 1 and str(bad) in out.stderr


def test_bifocal_detect_eval_gives_the_true_boxes_full_marks(tmp_path):
    scenario = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "security_4m.yaml"
    out = run("bifocal_reid_ros.cli.detect_eval", str(scenario), "--backend", "groundtruth", "--every", "60",
              "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    result = json.loads((tmp_path / "evaluation.json").read_text())["results"]["groundtruth"]
    bands = [b for view in result["views"].values() for b in view if b["truths"]]
    assert sum(b["truths"] for b in bands) >= 8
    assert all(b["recall"] == 1.0 and b["precision"] == 1.0 and b["ap"] == pytest.approx(1.0) for b in bands)
    assert (tmp_path / "recall.png").stat().st_size > 0
    assert "| rectilinear |" in (tmp_path / "evaluation.md").read_text()


def test_bifocal_detect_eval_runs_detector_node_s_sequence_detector_on_consecutive_frames(tmp_path):
    scenario = tmp_path / "two_people.yaml"
    scenario.write_text("rig: {file: default, height_m: 1.2, pitch_deg: 0.0}\nduration_s: 1.0\nrate_hz: 10.0\n"
                        "lux: 500.0\nseed: 3\npeople:\n"
                        "  - {id: a, texture: procedural, height_m: 1.75, waypoints: [[3.0, 0.6], [3.4, 0.0]], "
                        "speed_mps: 0.8, mode: once}\n"
                        "  - {id: b, texture: procedural, height_m: 1.70, waypoints: [[4.5, -1.0]], speed_mps: 0.0, "
                        "mode: once}\n")
    out = run("bifocal_reid_ros.cli.detect_eval", str(scenario), "--backend", "stereo_sequence", "--every", "1",
              "--out", str(tmp_path / "o"))
    assert out.returncode == 0, out.stderr
    views = json.loads((tmp_path / "o" / "evaluation.json").read_text())["results"]["stereo_sequence"]["views"]
    near = views["rectilinear"][0]  # 2-5 m (procedural people: HOG-verified only this near)
    assert near["truths"] == 20  # two people on all 10 consecutive frames
    assert near["recall"] >= 0.9 and near["precision"] >= 0.9, near
