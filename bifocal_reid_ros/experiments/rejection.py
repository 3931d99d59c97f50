"""(c) Candidate rejection by height (eq. 5): how many candidates go, and what it does to rank-1.

Gallery heights are drawn from N(1.75 m, 0.07 m) (PKU has no heights). Counts: eq. (5)
with gate e over ``simulate_rejection_cmc``'s populations, e the estimator's mean sigma at
a distance (what the system gates with) and, for comparison, assumed errors of 1-10 cm
(real detector boxes, posture, hair and shoes, none of which the simulator has).

Rank-1 re-ranking uses the real fused re-id distances of the overlap trials of (a): the
true person's distance and the impostors' distances of that trial; galleries larger than
the test set borrow impostor distances from the other trials at the same distance (fused
distances are normalised per probe, so they are comparable). The probe's measured height
is its true height plus the trial's real stereo error (rows "measured") or a N(0, e) draw
(rows "assumed"); rejected candidates are removed before ranking.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..perception.fusion import reject_by_height
from ..rig.precision import first_full_rank, simulate_rejection_cmc, worst_case_rank_cmc
from .identities import MU_HEIGHT_M, SIGMA_HEIGHT_M

GALLERY_SIZES = (10, 31, 100, 316)
ASSUMED_ERRORS_M = (0.01, 0.02, 0.05, 0.10)
_TRUE = "true"


@dataclass(frozen=True)
class Gate:
    """Height gate of experiment (a) at one distance.

    A gate of half-width 2 e [m] at one distance of (a); ``measured``: the probes' real stereo
    errors, else N(0, e) draws.
    """

    label: str
    distance: float
    e: float
    measured: bool


def gates_from_trials(results, distances, reference: float) -> list[Gate]:
    """Return the height gates of the trials.

    A measured gate per distance in ``distances`` with measured trials, then the assumed
    errors at the ``reference`` distance.
    """
    gates = []
    for d in distances:
        sigmas = [r.height_sigma for r in results if r.distance == d and r.measured_height is not None]
        if sigmas:
            gates.append(Gate(f"measured at {d:g} m", d, float(np.mean(sigmas)), True))
    return gates + [Gate(f"assumed e = {100 * e:g} cm at {reference:g} m", reference, e, False)
                    for e in ASSUMED_ERRORS_M]


def rejection_counts(gates, sizes=GALLERY_SIZES, trials: int = 2000, seed: int = 0) -> list[dict]:
    """Per gate and gallery size: mean candidates rejected and kept, true person kept [%]."""
    rows = []
    for g in gates:
        for s in sizes:
            sim = simulate_rejection_cmc(g.e, s, MU_HEIGHT_M, SIGMA_HEIGHT_M, trials, seed)
            rows.append({"gate": g.label, "e": g.e, "gallery_size": s, "rejected": float(s - sim.kept.mean()),
                         "kept": float(sim.kept.mean()), "true_kept": 100.0 * float(sim.true_kept.mean())})
    return rows


def _rank1(true_score, impostors, impostor_heights, true_height, measured, e) -> tuple[bool, bool]:
    """(rank-1 before, after rejection) of one synthetic gallery."""
    ranking = [(_TRUE, true_score)] + [(f"i{k}", s) for k, s in enumerate(impostors)]
    ranking.sort(key=lambda item: item[1])
    heights = {_TRUE: true_height, **{f"i{k}": h for k, h in enumerate(impostor_heights)}}
    kept, _ = reject_by_height(ranking, heights, measured, e)
    return ranking[0][0] == _TRUE, bool(kept) and kept[0][0] == _TRUE


def rerank(results, gates, sizes=GALLERY_SIZES, draws: int = 20, seed: int = 0) -> list[dict]:
    """Return rank-1 before and after height rejection, per gate and gallery size.

    Per gate and gallery size: rank-1 [%] before and after rejection over the overlap
    trials of (a) at the gate's distance (with a measured height for measured gates).
    """
    rows = []
    for g in gates:
        at = [r for r in results if r.fused and r.distance == g.distance
              and (r.measured_height is not None or not g.measured)]
        if not at:
            continue
        pool = np.array([s for r in at for pid, s in r.fused if pid != r.person_id])
        rng = np.random.default_rng([seed, len(rows)])
        for size in sizes:
            before = after = 0
            for r in at:
                scores = dict(r.fused)
                own = np.array([s for pid, s in r.fused if pid != r.person_id])
                for _ in range(draws):
                    n = size - 1
                    impostors = rng.choice(own, min(n, own.size), replace=False)
                    if n > own.size:
                        impostors = np.concatenate([impostors, rng.choice(pool, n - own.size)])
                    heights = rng.normal(MU_HEIGHT_M, SIGMA_HEIGHT_M, n)
                    error = r.measured_height - r.true_height if g.measured else rng.normal(0.0, g.e)
                    b, a = _rank1(scores[r.person_id], impostors, heights, r.true_height,
                                  r.true_height + error, g.e)
                    before += b
                    after += a
            total = len(at) * draws
            rows.append({"gate": g.label, "distance": g.distance, "e": g.e, "gallery_size": size,
                         "probes": len(at), "rank1_before": 100.0 * before / total,
                         "rank1_after": 100.0 * after / total})
    return rows


def candidate_rejection(errors_cm, gallery_size: int = 316, mu_p: float = MU_HEIGHT_M,
                        sigma_p: float = SIGMA_HEIGHT_M, trials: int = 2000, seed: int = 0) -> dict:
    """Experiment 5 (Fig. 13 protocol) per height precision e [cm].

    ``rank_wc``: first rank where the CMC of the per-person worst-case ranks s · p (eq. 6 at
    each person's true height, ``worst_case_rank_cmc``) reaches 100 %; ``rank_monte_carlo``:
    the same for ``simulate_rejection_cmc`` (measured height = true + N(0, e), ``trials``
    galleries), with ``true_kept_monte_carlo`` [%] the trials whose true person passed the gate.
    Returns ``{e_cm: {rank_wc, rank_monte_carlo, true_kept_monte_carlo, cmc_wc, cmc_monte_carlo}}``
    (CMCs in %, rank 1 .. gallery_size).
    """
    rows = {}
    for e_cm in errors_cm:
        _, worst = worst_case_rank_cmc(e_cm / 100.0, gallery_size, mu_p, sigma_p, seed)
        sim = simulate_rejection_cmc(e_cm / 100.0, gallery_size, mu_p, sigma_p, trials, seed)
        rows[f"{e_cm:g}"] = {"rank_wc": first_full_rank(worst), "rank_monte_carlo": sim.rank_100,
                             "true_kept_monte_carlo": 100.0 * float(sim.true_kept.mean()),
                             "cmc_wc": (100.0 * worst).tolist(),
                             "cmc_monte_carlo": (100.0 * sim.cmc).tolist()}
    return rows
