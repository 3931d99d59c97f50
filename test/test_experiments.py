"""End-to-end experiments (bifocal_reid_ros.experiments, bifocal_experiment) on small configurations."""
import json
import math

import cv2
import numpy as np
import pytest

from bifocal_reid_ros.cli import experiment as cli
from bifocal_reid_ros.experiments.distance import (TrialResult, enrol_rendered, overlap_gain, rank1_table,
                                                   run_distance, run_splits, working_range)
from bifocal_reid_ros.experiments.paper import gallery_height_distance, rank1_within_distance
from bifocal_reid_ros.experiments.height import run_height
from bifocal_reid_ros.experiments.identities import ReidSetup, fine_detail_identities, load_identities
from bifocal_reid_ros.experiments.rejection import gates_from_trials, rerank
from bifocal_reid_ros.experiments.scene import Scene
from bifocal_reid_ros.perception.detection import iou_matrix
from bifocal_reid_ros.sim.body import Body, Build
from bifocal_reid_ros.sim.textures import FINE_TEXTURE_SIZE, fine_detail_appearance
from bifocal_reid_ros.experiments.sweep import present_datasets, run_sweep
from bifocal_reid_ros.reid.datasets import load_dataset
from bifocal_reid_ros.reid.evaluation import SWEEP_LEVELS

SCALE = 0.5


@pytest.fixture(scope="module")
def scene():
    # True boxes: these tests check the experiments' bookkeeping at sizes (20 px people, a
    # half-scale rig) where the image detector finds nobody; the detector has its own test.
    return Scene(SCALE, boxes="true")


@pytest.fixture(scope="module")
def pku():
    # Module scope (the trained setup is shared), so conftest's function-scoped pku_reid
    # cannot be used; same skip and failure.
    from conftest import shared_pku
    return shared_pku()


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


def _result(distance, ranks, path="overlap", px=(60.0, 130.0)):
    return TrialResult(distance, "a", 1, {"fisheye": px[0], "rectilinear": px[1]}, ranks, path, 1.75)


def test_rank1_table_counts_first_places_per_system():
    systems = ("fisheye", "rectilinear", "multipath_no_height", "multipath")
    ranks = ((1, 2, 1, 1), (3, 1, None, 1), (1, 1, 2, None), (2, 2, 1, 1))
    trials = [_result(4.0, dict(zip(systems, r))) for r in ranks]
    (row,) = rank1_table(trials)
    assert (row["rank1_fisheye"], row["rank1_rectilinear"]) == (50.0, 50.0)
    assert (row["rank1_multipath_no_height"], row["rank1_multipath"]) == (50.0, 75.0)
    assert row["paths"] == {"overlap": 4} and row["trials"] == 4
    (gain,) = overlap_gain([row])
    assert gain["gain"] == 25.0 and gain["best_single"] == 50.0


def test_working_distance_helpers_on_hand_made_rows():
    # Rectilinear probe 256 px at 4 m -> 128 px at 8 m; fisheye 64 px at 4 m -> 128 px at 2 m.
    rows = [{"distance": d, "height_px_rectilinear": 1024 / d, "height_px_fisheye": 256 / d, "rank1_rectilinear": r,
             "rank1_fisheye": f} for d, r, f in ((2, 70, 60), (4, 80, 50), (8, 75, 30), (16, 50, 20))]
    assert gallery_height_distance(rows, "rectilinear") == pytest.approx(8.0)
    assert gallery_height_distance(rows, "fisheye") == pytest.approx(2.0)
    # Near value: best at or nearer than 8 m (80 at 4 m); level 70; 75 at 8 m, 50 at 16 m: 8 + 8 * 5 / 25.
    w = rank1_within_distance(rows, "rectilinear", 8.0)
    assert (w["near_rank1"], w["level"], w["open"]) == (80, 70, False)
    assert w["distance_m"] == pytest.approx(9.6)
    # Fisheye: near 60 at 2 m, level 50: still 50 at 4 m, 30 at 8 m -> 4 + 4 * 0 / 20.
    assert rank1_within_distance(rows, "fisheye", 2.0)["distance_m"] == pytest.approx(4.0)
    flat = [dict(r, rank1_rectilinear=80) for r in rows]
    assert rank1_within_distance(flat, "rectilinear", 8.0) == {"near_rank1": 80, "level": 70, "distance_m": 16,
                                                               "open": True}


class _MeanColour:
    """Stand-in extractor: the mean colour, which the resolution round trip keeps for flat images."""

    name, settings, dim, input_size = "lomo", {}, 3, (128, 48)

    def __call__(self, images):
        return images.reshape(len(images), -1, 3).mean(axis=1).astype(np.float32)


def _flat_dataset(root, people=16, seed=0):
    """Generic-layout data set of flat-colour images: a colour per person, camera noise on top."""
    rng = np.random.default_rng(seed)
    for pid in range(1, people + 1):
        colour = rng.uniform(40, 215, 3)
        (root / f"{pid:03d}").mkdir(parents=True)
        for cam in (1, 2):
            for k in range(2):
                pixel = np.clip(colour + rng.normal(0, 25, 3), 0, 255).astype(np.uint8)
                cv2.imwrite(str(root / f"{pid:03d}" / f"{cam:02d}_{k}.png"), np.tile(pixel, (128, 48, 1)))
    return root


def test_sweep_uses_the_same_splits_at_every_level(tmp_path):
    dataset = load_dataset(_flat_dataset(tmp_path / "flat"), "generic")
    extractors = {"lomo": _MeanColour()}
    result = run_sweep(dataset, splits=10, seed=4, methods=("lomo+euclidean",), extractors=extractors)
    assert len(result["splits"]) == 10 and all(len(s) == 8 for s in result["splits"])
    assert result["levels"] == [f"{level:g}" for level in SWEEP_LEVELS]
    # Flat images survive every round trip unchanged, so only the splits could differ between
    # levels: equal mean, std and mAP at every level say they are the same splits ...
    for key in ("rank1", "rank1_std", "mAP"):
        assert len(set(result[key]["lomo+euclidean"].values())) == 1, key
    assert result["relative_drop"]["lomo+euclidean"] == {"100_to_50": 0.0, "100_to_25": 0.0}
    # ... which matters: other splits give other scores on this data.
    other = run_sweep(dataset, splits=10, seed=5, methods=("lomo+euclidean",), extractors=extractors)
    assert other["splits"] != result["splits"]
    assert (other["rank1"], other["mAP"]) != (result["rank1"], result["mAP"])


def test_present_datasets_takes_what_a_reader_detects(tmp_path):
    _flat_dataset(tmp_path / "a", people=3)
    (tmp_path / "empty").mkdir()
    (tmp_path / "b" / "cam_a").mkdir(parents=True)
    (tmp_path / "b" / "cam_b").mkdir()
    readable, unreadable = present_datasets(tmp_path)
    assert [p.name for p in readable] == ["a", "b"] and [p.name for p in unreadable] == ["empty"]
    assert present_datasets(tmp_path / "absent") == ([], [])


def _textured_pku(root, people=8, seed=0):
    """PKU-layout data set of random textures (8 orientations per camera), for pipeline checks."""
    rng = np.random.default_rng(seed)
    for pid in range(1, people + 1):
        base = rng.integers(0, 256, (16, 6, 3), dtype=np.uint8)
        (root / f"{pid:03d}").mkdir(parents=True)
        for cam in ("01", "02"):
            for o in range(1, 9):
                noisy = np.clip(base + rng.normal(0, 10, base.shape), 0, 255).astype(np.uint8)
                cv2.imwrite(str(root / f"{pid:03d}" / f"{cam}_{o}.png"),
                            cv2.resize(noisy, (48, 128), interpolation=cv2.INTER_NEAREST))
    return root


def test_paper_writes_every_section(tmp_path):
    reid_root = tmp_path / "reid"
    data = _textured_pku(reid_root / "tiny")
    out = tmp_path / "out"
    argv = ["paper", "--reid-root", str(reid_root), "--dataset", str(data), "--splits", "2",
            "--sweep-methods", "lomo+euclidean", "--scale", "0.25", "--boxes", "true", "--overlap-identities", "6",
            "--overlap-splits", "2", "--large-gallery", "14",
            "--distances", "3,8", "--gallery-size", "60", "--monte-carlo-trials", "50",
            "--error-distances", "5", "--error-tracks", "2", "--mountings", "robot", "--lux", "1000",
            "--regions", "centre", "--out", str(out)]
    assert cli.main(argv) == 0
    paper = json.loads((out / "paper.json").read_text())
    assert {"sweep", "overlap", "working_distance", "height_error", "rejection"} <= set(paper)
    assert [(r["distance_m"], r["region"], r["lux"]) for r in paper["height_error"]] == [(5.0, "centre", 1000.0)]
    assert set(paper["height_error"][0]) == {"distance_m", "region", "pitch_deg", "lux", "single_sigma_m",
                                             "track_1s_sigma_m", "track_3s_sigma_m", "predicted_sigma_m"}
    assert list(paper["sweep"]) == ["tiny"]
    assert list(paper["sweep"]["tiny"]["lomo+euclidean"]) == [f"{level:g}" for level in SWEEP_LEVELS]
    assert all(0 <= r <= 100 for r in paper["sweep"]["tiny"]["lomo+euclidean"].values())
    assert list(paper["rejection"]) == ["1", "2", "5", "10", "20"]
    rank_wc = [r["rank_wc"] for r in paper["rejection"].values()]
    assert rank_wc == sorted(rank_wc) and 1 <= rank_wc[0] and rank_wc[-1] <= 60
    assert all(set(r) == {"rank_wc", "rank_monte_carlo"} for r in paper["rejection"].values())
    overlap = paper["overlap"]
    assert list(overlap["distances"]) == ["3", "8"] and overlap["gallery_size"] == 3
    # 14 = the 3 test identities + the 8 PKU-layout ones + 3 procedural ones.
    assert overlap["large_gallery"]["gallery_size"] == 14 and overlap["composition"]["procedural"] == 3
    assert overlap["trials_per_distance"] == 2 * 3 and overlap["boxes"] == "true"
    for block in (overlap, overlap["large_gallery"]):
        assert set(block["distances"]["3"]) >= {"fisheye", "rectilinear", "multipath", "multipath_no_height",
                                                "pixel_ratio_height", "pixel_ratio_area"}
        assert all(0 <= r[k] <= 100 for r in block["distances"].values() for k in ("fisheye", "rectilinear"))
    assert set(paper["working_distance"]) == {"fisheye", "rectilinear", "ratio_rectilinear_to_fisheye"}
    text = (out / "paper.md").read_text()
    for plot in ("sweep.png", "overlap.png", "height_error.png", "rejection_cmc.png"):
        assert f"]({plot})" in text and (out / plot).stat().st_size > 0
    assert "rank_wc" in text and "rank_monte_carlo" in text


def test_paper_rejects_unknown_sections(tmp_path, capsys):
    assert cli.main(["paper", "--sections", "sweep,nonsense", "--out", str(tmp_path)]) == 1
    assert "nonsense" in capsys.readouterr().err


def test_fine_detail_identities_are_deterministic_distinct_and_finer_than_the_far_fisheye():
    a = fine_detail_appearance(np.random.default_rng(5)).images[0]
    assert a.shape[:2] == FINE_TEXTURE_SIZE
    assert np.array_equal(a, fine_detail_appearance(np.random.default_rng(5)).images[0])
    looks = [p.appearance.images[0] for p in fine_detail_identities(12, seed=0)]
    assert all(not np.array_equal(x, y) for i, x in enumerate(looks) for y in looks[i + 1:])
    # The patterns sit on the garments' base colours: a person 58 px tall (the dewarped
    # fisheye at 12 m) keeps the mean colour but little of the pattern, 128 px keeps most.
    kept = []
    for look in looks:
        shirt = look[int(0.2 * 512):int(0.45 * 512), 20:172].astype(np.float64)
        at = {rows: cv2.resize(shirt, (round(shirt.shape[1] * rows / 512), round(shirt.shape[0] * rows / 512)),
                               interpolation=cv2.INTER_AREA) for rows in (128, 58)}
        assert np.allclose(at[58].mean(axis=(0, 1)), shirt.mean(axis=(0, 1)), atol=3)
        kept.append([shirt.std(axis=(0, 1)).sum()] + [at[rows].std(axis=(0, 1)).sum() for rows in (128, 58)])
    full, near, far = np.array(kept).T
    assert np.median(near / full) > 0.7
    assert np.median(far / near) < 0.7 and np.min(far / near) < 0.4  # the finest patterns are gone


def test_gallery_distractors_are_ranked_but_not_trained_on(pku):
    people = load_identities(pku, 0)[:12]
    reid = ReidSetup(people[:8], seed=1, test_ids=4, distractors=people[8:])
    assert len(reid.test) == 4 and len(reid.train) == 4 and len(reid.gallery) == 8
    (ranking,) = reid.rankings([people[8].appearance.images[0]])
    assert {pid for pid, _ in ranking} == {p.person_id for p in reid.test + people[8:]}
    assert set(reid.heights) == {p.person_id for p in reid.gallery}
    with pytest.raises(ValueError, match="distractor"):
        ReidSetup(people[:8], seed=1, test_ids=4, distractors=people[:1])


def test_split_trials_rank_each_probe_in_the_splits_that_test_it(scene):
    pool = enrol_rendered(scene, fine_detail_identities(6, seed=2), seed=2)
    extra = enrol_rendered(scene, fine_detail_identities(2, seed=2, first=6), seed=2)
    assert all(p.enrolled and p.gallery_height is not None for p in pool)
    setups = [ReidSetup(pool, seed=k, distractors=extra) for k in range(3)]
    out = run_splits(scene, setups, [4.0], seed=2)
    assert len(out["test"]) == len(out["all"]) == 3 * 3
    for trials, size in ((out["test"], 3), (out["all"], 5)):
        for t in trials:
            assert t.person_id in {p.person_id for p in setups[t.split].test}
            if t.fused:
                assert len(t.fused) == size
    # The large gallery only adds candidates: the true identity's rank can only grow.
    for small, large in zip(out["test"], out["all"]):
        for system in ("fisheye", "rectilinear"):
            if small.ranks[system] is not None:
                assert large.ranks[system] >= small.ranks[system]


def test_scene_boxes_come_from_the_image_detector_by_default():
    detected, true = Scene(1.0), Scene(1.0, boxes="true")
    assert detected.detector is not None and true.detector is None
    look = fine_detail_identities(1, seed=3)[0].appearance
    person = detected.person("a", look, 6.0, 0.0, 1.75, body=Body(Build(0.02, 0.02), 0.5))
    frame = detected.render(person, np.random.default_rng(3))
    boxes = {name: scene.views(frame) for name, scene in (("detector", detected), ("true", true))}
    for view in ("fisheye", "rectilinear"):
        found, truth = boxes["detector"][view], boxes["true"][view]
        assert found is not None and truth is not None
        assert found.box != truth.box  # not the renderer's box ...
        assert iou_matrix([found.box], [truth.box])[0, 0] > 0.5  # ... but the person
    with pytest.raises(ValueError, match="boxes"):
        Scene(0.5, boxes="oracle")
