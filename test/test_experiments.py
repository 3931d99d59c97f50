"""End-to-end experiments (bifocal_reid_ros.experiments, bifocal_experiment) on small configurations."""
import json
import math

import pytest

from bifocal_reid_ros.cli import experiment as cli
from bifocal_reid_ros.experiments.distance import TrialResult, rank1_table, run_distance, working_range
from bifocal_reid_ros.experiments.height import run_height
from bifocal_reid_ros.experiments.identities import ReidSetup, load_identities
from bifocal_reid_ros.experiments.rejection import gates_from_trials, rerank
from bifocal_reid_ros.experiments.scene import Scene

SCALE = 0.5


@pytest.fixture(scope="module")
def scene():
    return Scene(SCALE)


@pytest.fixture(scope="module")
def pku():
    # Module scope (the trained setup is shared), so conftest's function-scoped shared_data
    # cannot be used; same skip.
    from conftest import SHARED_DATA
    path = SHARED_DATA / "reid" / "pku_reid_62"
    if not path.is_dir():
        pytest.skip(f"needs {path} (absent on a fresh clone)")
    return path


@pytest.fixture(scope="module")
def reid(pku):
    # 30 identities (15 train, 15 test) keep the LOMO extraction and XQDA fit to seconds.
    return ReidSetup(load_identities(pku, 0)[:30], seed=0, test_ids=15)


def test_rank1_at_gallery_height_beats_rank1_at_20_px(scene, reid):
    f = scene.rig.rectilinear.fx
    at_128, at_20 = f * 1.75 / 128, f * 1.75 / 20  # rectilinear probe heights 128 px and 20 px
    rows = rank1_table(run_distance(scene, reid, [at_128, at_20], trials=15, seed=1))
    near, far = rows
    assert near["height_px_rectilinear"] == pytest.approx(128, rel=0.15)
    assert far["height_px_rectilinear"] == pytest.approx(20, rel=0.25)
    assert near["rank1_rectilinear"] > far["rank1_rectilinear"]
    assert near["rank1_multipath"] > far["rank1_multipath"]
    # The fisheye probe is below half the gallery height at both distances (its focal length
    # is less than half the rectilinear one), so neither is overlap: both are long.
    assert set(near["paths"]) == {"long"} and set(far["paths"]) == {"long"}


def test_paths_follow_visibility(scene, reid):
    rows = rank1_table(run_distance(scene, reid, [1.5, 3.0], trials=3, seed=2))
    assert rows[0]["paths"] == {"near": 3}      # feet below the rectilinear image at 1.5 m
    assert rows[1]["paths"] == {"overlap": 3}   # whole in both, fisheye still >= 64 px


def test_height_error_spread_matches_eq4(scene):
    identities = load_identities(None, 0)[:4]
    tracks, frames = 10, 4
    (row,) = run_height(scene, identities, [8.0], tracks, frames, seed=3, methods=("true_depth",))
    n = tracks * frames
    assert row.frames == n and row.failed == 0
    # Standard error of a sample std of n Gaussian draws: sigma / sqrt(2 (n - 1)).
    assert abs(row.std_error - row.sigma_model) < 3 * row.sigma_model / math.sqrt(2 * (n - 1))
    assert row.filtered_sigma_model == pytest.approx(row.sigma_model / math.sqrt(frames), rel=0.05)


def _trial(error_sigmas, sigma=0.01, people=31):
    fused = [("true", 0.5)] + [(f"x{k}", 1.0 + k / people) for k in range(people - 1)]
    return TrialResult(5.0, "true", 1, {}, {}, "overlap", 1.75, 1.75 + error_sigmas * sigma, sigma, 0, fused)


@pytest.mark.parametrize("error_sigmas", [-1.99, -1.0, 0.0, 1.5, 1.99])
def test_rejection_keeps_the_true_person_inside_2_sigma(error_sigmas):
    trials = [_trial(error_sigmas)]
    gates = [g for g in gates_from_trials(trials, [5.0], 5.0) if g.measured]
    for row in rerank(trials, gates, sizes=(10, 31, 316), draws=5):
        assert row["rank1_before"] == 100.0 and row["rank1_after"] == 100.0


def test_rejection_drops_the_true_person_outside_2_sigma():
    trials = [_trial(2.5)]
    gates = [g for g in gates_from_trials(trials, [5.0], 5.0) if g.measured]
    assert all(row["rank1_after"] == 0.0 for row in rerank(trials, gates, sizes=(10, 100), draws=3))


def test_working_range_interpolates_and_flags_open_ends():
    w = working_range([1, 2, 3, 4], [20, 80, 60, 20], 40)
    assert (w["best"], w["threshold"]) == (80, 40)
    assert w["low"] == pytest.approx(2 - 40 / 60) and w["high"] == pytest.approx(3.5)
    assert not (w["open_low"] or w["open_high"])
    w = working_range([1, 2, 3], [50, 60, 40], 30)
    assert (w["low"], w["high"], w["open_low"], w["open_high"]) == (1, 3, True, True)


def test_cli_writes_markdown_json_and_plots(tmp_path, pku):
    small = tmp_path / "pku"
    small.mkdir()
    for person in sorted(p for p in pku.iterdir() if p.is_dir())[:8]:
        (small / person.name).symlink_to(person)
    out = tmp_path / "out"
    argv = ["all", "--dataset", str(small), "--scale", "0.25", "--trials", "2", "--test-ids", "4",
            "--distances", "1.5,3", "--height-distances", "3", "--tracks", "1", "--frames", "2",
            "--rejection-distances", "3", "--out", str(out), "--format", "json"]
    assert cli.main(argv) == 0
    for name in ("distance", "height", "rejection"):
        assert (out / f"{name}.png").stat().st_size > 0
        text = (out / f"{name}.md").read_text()
        assert "python -m bifocal_reid_ros.cli.experiment all --dataset" in text
        data = json.loads((out / f"{name}.json").read_text())
        assert data["seed"] == 0 and data["scale"] == 0.25
    assert len(json.loads((out / "distance.json").read_text())["trials"]) == 4
