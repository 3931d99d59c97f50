"""Precision model (DESIGN.md section 3) and the bifocal_tables CLI against hand computations."""
import json
import math

import numpy as np
import pytest

from bifocal_reid_ros.cli import tables
from bifocal_reid_ros.rig import precision as P


def run_json(capsys, *argv):
    assert tables.main(["--format", "json", "--trials", "300", *argv]) == 0
    return json.loads(capsys.readouterr().out)


def row(rows, **match):
    found = [r for r in rows if all(math.isclose(r[k], v) for k, v in match.items())]
    assert len(found) == 1, match
    return found[0]


def test_formulas_by_hand():
    # Working distance: Z = f h_pW / (h_pI p) = 5e-3 m * 1.75 m / (128 * 5.86e-6 m)
    assert P.working_distance(5.0, 5.86, 1.75, 128) == pytest.approx(5e-3 * 1.75 / (128 * 5.86e-6))
    # 1936 px * 5.86 um = 11.345 mm sensor width, 5 mm lens: 2 atan(5.673 / 5) ~ 97 deg (DESIGN s.2)
    assert P.horizontal_fov_deg(5.0, 1936, 5.86) == pytest.approx(math.degrees(2 * math.atan(5.67248 / 5)))
    # (1): Z = 10, f = 853, B = 0.21, sigma_m = 0.25
    assert P.depth_sigma(10.0, 853, 0.21, 0.25) == pytest.approx(100 / (853 * 0.21) * 0.25)
    # (1) solved for sigma_m: resolve 5 cm at 10 m
    assert P.parallax_sigma_for_depth_step(10.0, 853, 0.21, 0.05) == pytest.approx(0.05 * 853 * 0.21 / 100)
    # (4) at 90 deg pitch is sigma_Z alone, at 0 deg sigma_Y alone
    assert P.height_sigma(90.0, 0.3, 0.1) == pytest.approx(0.3)
    assert P.height_sigma(0.0, 0.3, 0.1) == pytest.approx(0.1)


def test_tables_reproduce_hand_values(capsys):
    out = run_json(capsys)
    wd = row(out["working_distance"], focal_mm=8.0)
    assert wd["Z_m"] == pytest.approx(8e-3 * 1.75 / (128 * 5.86e-6))
    par = row(out["parallax"], Z_m=7.0, resolve_m=0.01)
    assert par["sigma_m_px"] == pytest.approx(0.01 * 853 * 0.21 / 49)

    sz = 100 / (853 * 0.21) * 0.25
    border = row(out["precision_border"], sigma_m_px=0.25, Z_m=10.0)
    assert border["sigma_Z_m"] == pytest.approx(sz)
    # Border of a 1936 x 1216 image, principal point at the centre: x - ppx = 968, y - ppy = 608.
    assert border["sigma_X_m"] == pytest.approx(math.sqrt((968 / 853 * sz) ** 2 + (10 / 853 * 1.0) ** 2))
    assert border["sigma_Y_m"] == pytest.approx(math.sqrt((608 / 853 * sz) ** 2 + (10 / 853 * 1.0) ** 2))

    hp = row(out["height_precision"], pitch_deg=45.0, sigma_m_px=0.25, Z_m=10.0)
    s45 = math.sin(math.radians(45))
    best_y = 10 / 853
    worst_y = math.sqrt((608 / 853 * sz) ** 2 + (10 / 853) ** 2)
    assert hp["best_m"] == pytest.approx(math.sqrt((s45 * sz) ** 2 + (s45 * best_y) ** 2))
    assert hp["worst_m"] == pytest.approx(math.sqrt((s45 * sz) ** 2 + (s45 * worst_y) ** 2))
    top = row(out["height_precision"], pitch_deg=90.0, sigma_m_px=1.0, Z_m=20.0)
    assert top["best_m"] == pytest.approx(400 / (853 * 0.21)) == pytest.approx(top["worst_m"])


def test_options_change_the_tables(capsys):
    out = run_json(capsys, "--focal-px", "1000", "--baseline", "0.5", "--sigma-m", "2", "--depths", "4",
                   "--width", "1000", "--height", "800", "--sigma-x", "3")
    r = out["precision_border"][0]
    sz = 16 / (1000 * 0.5) * 2
    assert r["sigma_Z_m"] == pytest.approx(sz)
    assert r["sigma_X_m"] == pytest.approx(math.sqrt((500 / 1000 * sz) ** 2 + (4 / 1000 * 3) ** 2))


def test_json_has_exactly_the_documented_lists(capsys):
    out = run_json(capsys)
    keys = {
        "working_distance": {"focal_mm", "hfov_deg", "Z_m"},
        "parallax": {"Z_m", "resolve_m", "sigma_m_px"},
        "precision_border": {"sigma_m_px", "Z_m", "sigma_X_m", "sigma_Y_m", "sigma_Z_m"},
        "height_precision": {"pitch_deg", "sigma_m_px", "Z_m", "best_m", "worst_m"},
        "candidate_rejection": {"e_m", "gallery_size", "rank_wc", "rank_monte_carlo", "rejected_fraction"},
    }
    assert set(out) == set(keys)
    for name, fields in keys.items():
        assert out[name] and all(set(r) == fields for r in out[name]), name
    assert [r["focal_mm"] for r in out["working_distance"]] == [4, 5, 6, 7, 8, 9, 10, 11, 12]
    assert [r["e_m"] for r in out["candidate_rejection"]] == [0.01, 0.02, 0.05, 0.1, 0.2]
    assert {r["pitch_deg"] for r in out["height_precision"]} == {0, 10, 45, 65, 90}
    for key in ("rank_wc", "rank_monte_carlo"):
        ranks = [r[key] for r in out["candidate_rejection"]]
        assert ranks == sorted(ranks) and all(1 <= k <= 316 for k in ranks), key


def test_indistinguishable_fraction_is_the_gaussian_interval_mass():
    # Probe at the mean: [mu - 2e, mu + 2e]; e = sigma_P / 2 -> +-1 sigma (68.27 %), e = sigma_P -> +-2 sigma.
    assert P.indistinguishable_fraction(1.75, 0.035, 1.75, 0.07) == pytest.approx(0.682689, abs=1e-6)
    assert P.indistinguishable_fraction(1.75, 0.07, 1.75, 0.07) == pytest.approx(0.954500, abs=1e-6)
    assert P.worst_case_rank(316, 0.5) == pytest.approx(158)


def test_gate_keeps_the_true_person_within_two_sigma():
    e = 0.05
    errors = np.linspace(-2 * e, 2 * e, 41)
    assert np.all(P.keep_candidates(1.80, 1.80 + errors, e))
    assert not np.any(P.keep_candidates(1.80, 1.80 + np.array([-2.01 * e, 2.01 * e]), e))
    low, high = P.rejection_interval(1.80, e)
    assert (low, high) == pytest.approx((1.70, 1.90))


def test_rejection_cmc_monotone_and_complete():
    sim = P.simulate_rejection_cmc(0.05, gallery_size=100, trials=3000, seed=1)
    assert np.all(np.diff(sim.cmc) >= 0)
    assert sim.cmc[-1] == 1.0
    assert sim.cmc[sim.rank_100 - 2] < 1.0 <= sim.cmc[sim.rank_100 - 1]
    assert sim.rank_100 == sim.kept.max()
    # Another gallery person g is kept when |g - h_meas| <= 2e; g - h_meas ~ N(0, sqrt(2 sigma_P^2 + e^2)):
    # P = erf(2e / (sqrt(2) sqrt(2*0.07^2 + 0.05^2))) = erf(0.1 / (sqrt(2) * 0.11091)) = 0.6327.
    others = (sim.kept - sim.true_kept) / 99
    assert others.mean() == pytest.approx(0.6327, abs=0.01)
    # The true person survives the 2e gate with probability erf(sqrt(2)) = 0.9545.
    assert sim.true_kept.mean() == pytest.approx(0.9545, abs=0.015)


def test_rejection_cmc_limits():
    exact = P.simulate_rejection_cmc(0.0, gallery_size=50, trials=100, seed=2)
    assert exact.rank_100 == 1 and exact.true_kept.all()  # error-free height singles out the person
    # e >> sigma_P: the gate keeps (nearly) all 50 unless |error| > 2e (4.55 % of trials).
    vague = P.simulate_rejection_cmc(1.0, gallery_size=50, trials=2000, seed=2)
    assert vague.rank_100 == 50
    assert vague.rejected_fraction == pytest.approx(1 - 0.9545, abs=0.015)


def test_simulation_is_seeded():
    a = P.simulate_rejection_cmc(0.02, 80, trials=200, seed=7)
    b = P.simulate_rejection_cmc(0.02, 80, trials=200, seed=7)
    np.testing.assert_array_equal(a.cmc, b.cmc)


def test_plots_are_written(tmp_path, capsys):
    assert tables.main(["--trials", "100", "--plots", str(tmp_path / "plots")]) == 0
    assert "## Working distance" in capsys.readouterr().out
    pngs = sorted((tmp_path / "plots").glob("*.png"))
    assert [p.name for p in pngs] == ["height_precision_vs_pitch.png", "precision_vs_depth.png",
                                      "rejection_cmc.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


@pytest.mark.parametrize("argv, needle", [
    (["--baseline", "-1"], "--baseline"),
    (["--sigma-m", "0.5,-1"], "--sigma-m"),
    (["--gallery-size", "0"], "--gallery-size"),
    (["--depths", "a,b"], "--depths"),
    (["--format", "xml"], "--format"),
])
def test_bad_options_exit_nonzero(argv, needle, capsys):
    try:
        code = tables.main(argv)
    except SystemExit as exc:  # argparse type errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("error:") and needle in err and err.count("\n") == 1


def test_functions_name_bad_arguments():
    with pytest.raises(ValueError, match="depth"):
        P.depth_sigma(-1.0, 853, 0.21, 0.25)
    with pytest.raises(ValueError, match="baseline"):
        P.parallax_sigma_for_depth_step(10.0, 853, 0.0, 0.05)
    with pytest.raises(ValueError, match="gallery_size"):
        P.simulate_rejection_cmc(0.05, gallery_size=2.5)


def test_worst_case_rank_on_hand_computed_heights():
    # e = sigma_P / 2, so the gate h +- 2e is h +- 1 sigma_P. Standard normal masses:
    # at mu: P(-1 < z < 1) = 0.682689 -> 100 p = 68.27 -> rank 69;
    # at mu + sigma: P(0 < z < 2) = 0.477250 -> 47.73 -> 48;
    # at mu + 2 sigma: P(1 < z < 3) = 0.498650 - 0.341345 = 0.157305 -> 15.73 -> 16.
    heights = [1.75, 1.82, 1.89]
    assert P.worst_case_ranks(heights, 0.035, 100, 1.75, 0.07).tolist() == [69, 48, 16]
    # Symmetric below the mean; a gate of zero width leaves only the person itself (rank 1).
    assert P.worst_case_ranks([1.68, 1.61], 0.035, 100, 1.75, 0.07).tolist() == [48, 16]
    assert P.worst_case_ranks(heights, 0.0, 100, 1.75, 0.07).tolist() == [1, 1, 1]
    cmc = P.cmc_of_ranks([69, 48, 16], 100)
    assert cmc[14] == 0 and cmc[15] == pytest.approx(1 / 3) and cmc[47] == pytest.approx(2 / 3)
    assert cmc[67] < 1.0 and P.first_full_rank(cmc) == 69


def test_worst_case_cmc_reaches_100_near_the_population_mean():
    # The person closest to the mean has the largest p: rank_wc is at most ceil(s p(mu)).
    for e, p_at_mean in ((0.01, 0.224903), (0.05, 0.846873)):  # erf(2e / (sqrt(2) 0.07))
        ranks, cmc = P.worst_case_rank_cmc(e, 316, 1.75, 0.07, seed=3)
        assert P.first_full_rank(cmc) == ranks.max() <= math.ceil(316 * p_at_mean)
        assert ranks.max() >= 0.95 * 316 * p_at_mean  # 316 draws put someone near the mean
