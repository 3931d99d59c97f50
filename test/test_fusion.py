"""Fusion core: path rule at the view boundaries, eq. (5) rejection, score fusion, decision."""
import dataclasses

import numpy as np
import pytest

from bifocal_reid_ros.perception.fusion import (PATH_LONG, PATH_NEAR, PATH_OVERLAP, FusionSettings, TrackEvidence,
                                                ViewObservation, choose_path, decide, fuse_rankings, reject_by_height)
from bifocal_reid_ros.perception.height import TrackHeight

# Fisheye view 200 x 150, rectilinear 320 x 240; usable probes are >= 0.5 * 128 = 64 px tall.
SETTINGS = FusionSettings(fisheye_size=(200, 150), rectilinear_size=(320, 240), gallery_height_px=128,
                          min_height_fraction=0.5, border_px=1)
RANKING = (("a", 1.0),)


def obs(box, probe=None, ranking=RANKING):
    return ViewObservation(box, box[3] if probe is None else probe, ranking)


def track_height(h, sigma):
    return TrackHeight(1, h, sigma, 5, np.array([0.0, -0.5, 4.0]), np.array([0.0, 1.2, 4.0]), 4.0, 0.0)


@pytest.mark.parametrize("true_height", [1.55, 1.75, 1.95])
@pytest.mark.parametrize("sigma", [0.01, 0.05, 0.2])
def test_rejection_keeps_the_true_person_for_errors_within_two_sigma(true_height, sigma):
    gallery = {"true": true_height, "short": true_height - 0.5, "tall": true_height + 0.5}
    ranking = [("true", 1.0), ("short", 1.1), ("tall", 1.2), ("nobody_knows", 1.3)]
    for error in np.linspace(-2.0, 2.0, 41) * sigma * (1 - 1e-9):
        kept, rejected = reject_by_height(ranking, gallery, true_height + error, sigma)
        assert "true" in dict(kept) and "nobody_knows" in dict(kept)
        # 0.5 m away is outside [h - 2e, h + 2e] whenever 2e + |error| < 0.5.
        if 4 * sigma < 0.5:
            assert set(rejected) == {"short", "tall"}
    kept, rejected = reject_by_height(ranking, gallery, true_height + 2.2 * sigma, sigma)
    assert "true" in rejected  # just outside the gate: eq. (5) drops it


@pytest.mark.parametrize("fisheye_box, rect_box, path", [
    ((50, 20, 40, 100), (100, 50, 30, 64), PATH_OVERLAP),     # both whole, both >= 64 px
    ((50, 20, 40, 100), (100, 50, 30, 63), PATH_NEAR),        # rectilinear probe one pixel short
    ((50, 20, 40, 100), (100, 0, 30, 200), PATH_NEAR),        # rectilinear box at the top edge: head cut
    ((50, 20, 40, 100), (100, 1, 30, 200), PATH_OVERLAP),     # one pixel inside: whole
    ((50, 20, 40, 63), (100, 50, 30, 64), PATH_LONG),         # fisheye too small
    ((50, 20, 40, 130), (100, 50, 30, 64), PATH_LONG),        # fisheye box reaches the last row 149: feet cut
    ((50, 20, 40, 129), (100, 50, 30, 64), PATH_OVERLAP),     # one row less fits
    ((160, 20, 40, 100), (100, 50, 30, 64), PATH_LONG),       # fisheye box at the right edge (x + w = 200)
    (None, (100, 50, 30, 64), PATH_LONG),
    ((50, 20, 40, 100), None, PATH_NEAR),
    ((50, 20, 40, 40), (100, 50, 30, 50), PATH_LONG),         # neither usable: the taller probe's view
    ((50, 20, 40, 60), (100, 50, 30, 50), PATH_NEAR),
])
def test_path_at_the_view_boundaries(fisheye_box, rect_box, path):
    fisheye = obs(fisheye_box) if fisheye_box else None
    rect = obs(rect_box) if rect_box else None
    assert choose_path(fisheye, rect, SETTINGS) == path


def test_fusion_ranks_the_right_person_first_when_one_view_is_ambiguous():
    # Fisheye cannot tell a from b; the rectilinear view (other metric scale) prefers b clearly.
    fisheye = obs((50, 20, 40, 100), ranking=(("a", 1.0), ("b", 1.02), ("c", 3.0), ("d", 3.5)))
    rect = obs((100, 50, 30, 100), ranking=(("b", 10.0), ("a", 30.0), ("c", 32.0), ("d", 35.0)))
    alone = decide(1, fisheye, None, None, {}, SETTINGS)
    assert alone.path == PATH_NEAR and alone.person_id == ""  # margin 2 % < min_confidence
    fused = decide(1, fisheye, rect, None, {}, SETTINGS)
    assert fused.path == PATH_OVERLAP and fused.person_id == "b"
    # By hand: medians 2.01 and 31; b = (1.02/2.01 + 10/31)/2, a = (1/2.01 + 30/31)/2.
    b, a = (1.02 / 2.01 + 10 / 31) / 2, (1 / 2.01 + 30 / 31) / 2
    assert fused.ranking[0] == ("b", pytest.approx(b)) and fused.ranking[1] == ("a", pytest.approx(a))
    assert fused.confidence == pytest.approx((a - b) / a)
    # Raw distances averaged would let the rectilinear scale decide everything: c would beat a.
    assert [p for p, _ in fused.ranking] == ["b", "a", "c", "d"]


def test_person_missing_from_one_views_top_k_takes_that_views_worst_score():
    fused = dict(fuse_rankings([(("a", 1.0), ("b", 2.0), ("c", 3.0)), (("a", 4.0), ("b", 2.0))]))
    assert fused["c"] == pytest.approx((3.0 / 2.0 + 4.0 / 3.0) / 2)


def test_height_rejection_resolves_an_ambiguous_view():
    fisheye = obs((50, 20, 40, 100), ranking=(("a", 1.0), ("b", 1.02), ("c", 3.0), ("d", 3.5)))
    gallery = {"a": 1.60, "b": 1.84, "c": 1.83}  # d: height unknown, never rejected
    d = decide(1, fisheye, None, track_height(1.85, 0.02), gallery, SETTINGS)
    assert d.rejected == ["a"] and d.person_id == "b"
    assert [p for p, _ in d.ranking] == ["b", "c", "d"]
    assert d.confidence == pytest.approx((3.0 - 1.02) / 3.0)


def test_unknown_when_nobody_is_clearly_closer_than_the_crowd():
    flat = obs((50, 20, 40, 100), ranking=(("a", 1.0), ("b", 1.1), ("c", 1.1), ("d", 1.2)))
    d = decide(1, flat, None, None, {}, SETTINGS)
    assert d.person_id == "" and d.ranking[0][0] == "a"  # 1.0 / 1.1 = 0.91 > unknown_distance 0.8
    everyone_rejected = decide(1, flat, None, track_height(1.2, 0.01), dict.fromkeys("abcd", 1.8), SETTINGS)
    assert everyone_rejected.person_id == "" and everyone_rejected.ranking == []
    assert len(everyone_rejected.rejected) == 4


def test_a_gallery_heights_sigma_widens_the_gate():
    # Track 1.80 +- 0.02 m: the gate alone is [1.76, 1.84]. A gallery height measured at enrolment
    # with sigma 0.03 gives e = sqrt(0.02^2 + 0.03^2) = 0.0361, gate [1.728, 1.872].
    ranking = [("exact", 1.0), ("measured", 1.1), ("far", 1.2)]
    gallery = {"exact": 1.74, "measured": (1.74, 0.03), "far": (1.60, 0.03)}
    kept, rejected = reject_by_height(ranking, gallery, 1.80, 0.02)
    assert [p for p, _ in kept] == ["measured"] and rejected == ["exact", "far"]


def test_height_floor_keeps_a_person_measured_a_few_centimetres_off():
    # Tight sigmas from the stereo filter alone would reject the same person seen 6 cm taller
    # at enrolment (posture, hair, box extent); the floor keeps them, a 15 cm difference still goes.
    ranking = [("owner", 1.0), ("other", 1.5)]
    gallery = {"owner": (1.81, 0.006), "other": (1.60, 0.006)}
    kept, rejected = reject_by_height(ranking, gallery, 1.75, 0.01)
    assert rejected == ["owner", "other"] and kept == []
    kept, rejected = reject_by_height(ranking, gallery, 1.75, 0.01, floor_m=0.04)
    assert [p for p, _ in kept] == ["owner"] and rejected == ["other"]
    fisheye = obs((50, 20, 40, 100), ranking=ranking)
    assert decide(1, fisheye, None, track_height(1.75, 0.01), gallery, SETTINGS).person_id == "owner"
    no_floor = dataclasses.replace(SETTINGS, height_floor_m=0.0)
    assert decide(1, fisheye, None, track_height(1.75, 0.01), gallery, no_floor).person_id == ""


def test_track_evidence_keeps_a_track_named_through_a_bad_frame_within_its_window():
    # Clear frames of "owner" (0.5 against a typical 1.0), then one bad frame (a cut box): the
    # owner far down (1.6), "b" first. Alone that frame names b.
    clear = (("owner", 0.5), ("b", 1.0), ("c", 1.1))
    bad = (("b", 0.7), ("c", 1.1), ("owner", 1.6))
    box = (50, 20, 40, 100)
    evidence = TrackEvidence(window_s=1.0)
    for t in (0.0, 0.1, 0.2):
        assert decide(1, obs(box, ranking=clear), None, None, {}, SETTINGS, evidence, t).person_id == "owner"
    assert decide(1, obs(box, ranking=bad), None, None, {}, SETTINGS).person_id == "b"
    pooled = decide(1, obs(box, ranking=bad), None, None, {}, SETTINGS, evidence, 0.3)
    assert pooled.person_id == "owner"
    # The median, not the mean: the bad frame does not move the owner's score (the mean: 0.74).
    assert dict(pooled.ranking)["owner"] == pytest.approx(0.5)
    # Once most of the window is bad frames, they decide.
    for t in (0.4, 0.5, 0.6):
        later = decide(1, obs(box, ranking=bad), None, None, {}, SETTINGS, evidence, t)
    assert later.person_id == "b"


def test_track_evidence_window_zero_decides_each_frame_alone_and_tracks_stay_apart():
    evidence = TrackEvidence(window_s=0.0)
    first, second = (("a", 0.3), ("b", 1.0)), (("b", 0.3), ("a", 1.0))
    box = (50, 20, 40, 100)
    assert decide(1, obs(box, ranking=first), None, None, {}, SETTINGS, evidence, 0.0).person_id == "a"
    assert decide(1, obs(box, ranking=second), None, None, {}, SETTINGS, evidence, 0.1).person_id == "b"
    pooling = TrackEvidence(window_s=5.0)
    assert pooling.pool(1, 0.0, first)[0][0] == "a"
    assert pooling.pool(2, 0.0, second)[0][0] == "b"  # another track's frames do not mix in


def test_track_evidence_scores_a_person_missing_from_a_frame_with_its_largest():
    evidence = TrackEvidence(window_s=5.0)
    evidence.pool(1, 0.0, [("a", 0.5), ("b", 1.0), ("c", 2.0)])
    pooled = dict(evidence.pool(1, 1.0, [("b", 0.4), ("a", 0.8)]))  # c not listed: takes 0.8
    assert pooled == pytest.approx({"a": 0.65, "b": 0.7, "c": 1.4})


def test_track_evidence_forgets_silent_tracks_and_refuses_older_stamps():
    evidence = TrackEvidence(window_s=1.0)
    evidence.pool(1, 0.0, [("a", 0.5), ("b", 1.0)])
    evidence.expire(0.5)
    assert evidence.pool(1, 0.6, [("b", 0.5), ("a", 1.0)]) == [("a", 0.75), ("b", 0.75)]
    evidence.expire(2.0)  # no frame of track 1 within [1.0, 2.0]: a new track 1 starts afresh
    assert evidence.pool(1, 2.0, [("b", 0.5), ("a", 1.0)]) == [("b", 0.5), ("a", 1.0)]
    with pytest.raises(ValueError, match="older than its last"):
        evidence.pool(1, 1.5, [("a", 0.5)])
    with pytest.raises(ValueError, match="window_s"):
        TrackEvidence(-1.0)
