"""Markdown tables and PNG plots of the experiments (the JSON is the results dicts as they are)."""
from __future__ import annotations

import numpy as np

from .distance import SYSTEMS

_LABELS = {"fisheye": "fisheye alone (dewarped)", "rectilinear": "rectilinear alone",
           "multipath_no_height": "multipath, no height rejection", "multipath": "multipath"}


def _f(value, digits=1, scale=1.0):
    return "–" if value is None or (isinstance(value, float) and not np.isfinite(value)) else \
        f"{value * scale:.{digits}f}"


def _table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows])


def distance_markdown(rows, ranges, gains) -> str:
    """Return the distance experiment's markdown: rank-1 per system and distance, working ranges and gains."""
    out = ["Rank-1 [%] per system; probe height = mean true box height [px] per view; "
           "paths = multipath path counts.", "",
           _table(["distance [m]", "probe px fisheye", "probe px rect.", "paths"] + [_LABELS[s] for s in SYSTEMS],
                  [[_f(r["distance"], 1), _f(r["height_px_fisheye"], 0), _f(r["height_px_rectilinear"], 0),
                    " ".join(f"{k} {v}" for k, v in r["paths"].items())] +
                   [_f(r[f"rank1_{s}"]) for s in SYSTEMS] for r in rows])]
    out += ["", "Working range: distances around the best rank-1 where rank-1 stays at or above the "
            "threshold (one level for all: a fraction of the better single view's best rank-1; linear "
            "interpolation between distances, "
            "'≥' / '≤': still above at the last / first distance tried).", "",
            _table(["system", "best rank-1 [%]", "at [m]", "threshold [%]", "from [m]", "to [m]"],
                   [[_LABELS[s], _f(w["best"]), _f(w["best_distance"]), _f(w["threshold"]),
                     ("≤ " if w["open_low"] else "") + _f(w["low"]),
                     ("≥ " if w["open_high"] else "") + _f(w["high"])] for s, w in ranges.items()])]
    if gains:
        out += ["", "Overlap (multipath took the overlap path in most trials): multipath rank-1 minus the "
                "better single view's [points].", "",
                _table(["distance [m]", "multipath [%]", "better single view [%]", "gain [points]"],
                       [[_f(g["distance"]), _f(g["multipath"]), _f(g["best_single"]), _f(g["gain"])]
                        for g in gains])]
    return "\n".join(out)


def height_markdown(rows) -> str:
    """Return the markdown table of the height errors per distance and method."""
    return _table(["distance [m]", "method", "frames", "mean error [mm]", "std [mm]", "eq. (4) sigma [mm]",
                   "tracks", "filtered mean [mm]", "filtered std [mm]", "filtered sigma [mm]", "failed"],
                  [[_f(r["distance"]), r["method"], r["frames"], _f(r["mean_error"], 1, 1e3),
                    _f(r["std_error"], 1, 1e3), _f(r["sigma_model"], 1, 1e3), r["tracks"],
                    _f(r["filtered_mean_error"], 1, 1e3), _f(r["filtered_std_error"], 1, 1e3),
                    _f(r["filtered_sigma_model"], 1, 1e3), r["failed"]] for r in rows])


def rejection_markdown(counts, reranked) -> str:
    """Return the rejection experiment's markdown: candidates rejected, rank-1 before and after rejection."""
    return "\n".join([
        "Candidates rejected by eq. (5) (gate 2e), mean over simulated galleries.", "",
        _table(["gate", "e [mm]", "gallery size", "rejected", "kept", "true person kept [%]"],
               [[c["gate"], _f(c["e"], 1, 1e3), c["gallery_size"], _f(c["rejected"]), _f(c["kept"]),
                 _f(c["true_kept"])] for c in counts]),
        "", "Rank-1 [%] before and after removing the rejected candidates (real fused re-id distances).", "",
        _table(["gate", "e [mm]", "gallery size", "probes", "rank-1 before", "rank-1 after"],
               [[r["gate"], _f(r["e"], 1, 1e3), r["gallery_size"], r["probes"], _f(r["rank1_before"]),
                 _f(r["rank1_after"])] for r in reranked])])


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def distance_plot(rows, path) -> None:
    """Plot rank-1 against distance per system into ``path``."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    d = [r["distance"] for r in rows]
    for s, style in zip(SYSTEMS, ("o-", "s-", "^:", "D-")):
        ax.plot(d, [r[f"rank1_{s}"] for r in rows], style, label=_LABELS[s])
    ax.set_xlabel("distance [m]")
    ax.set_ylabel("rank-1 [%]")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def height_plot(rows, path) -> None:
    """Error mean +- std per method against eq. (4)'s sigma at the measured head rows."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    first = sorted({r["method"] for r in rows})[0]
    band = sorted((r["distance"], r["sigma_model"], r["filtered_sigma_model"]) for r in rows if r["method"] == first)
    z = np.array([b[0] for b in band])
    single, filtered = (1e3 * np.array([b[k] for b in band]) for k in (1, 2))
    ax.fill_between(z, -single, single, color="0.85", label="eq. (4) ±σ, single frame")
    ax.plot(z, filtered, "k--", lw=0.8, label="eq. (4) ±σ/√n, filtered track")
    ax.plot(z, -filtered, "k--", lw=0.8)
    for k, method in enumerate(sorted({r["method"] for r in rows})):
        at = [r for r in rows if r["method"] == method]
        dd = np.array([r["distance"] for r in at]) + 0.08 * (k - 0.5)
        ax.errorbar(dd, [1e3 * r["mean_error"] for r in at], [1e3 * r["std_error"] for r in at], fmt="o",
                    capsize=3, label=f"{method}: single frame mean ± std")
        ax.errorbar(dd + 0.16, [1e3 * r["filtered_mean_error"] for r in at],
                    [1e3 * r["filtered_std_error"] for r in at], fmt="s", capsize=3, mfc="none",
                    label=f"{method}: filtered track mean ± std")
    ax.set_xlabel("distance [m]")
    ax.set_ylabel("height error [mm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def rejection_plot(counts, reranked, path) -> None:
    """Plot the kept candidates and rank-1 before and after rejection against gallery size into ``path``."""
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    for gate in dict.fromkeys(c["gate"] for c in counts):
        at = [c for c in counts if c["gate"] == gate]
        a.plot([c["gallery_size"] for c in at], [c["kept"] for c in at], "o-", label=gate)
    a.set_xscale("log")
    a.set_yscale("log")
    a.set_xlabel("gallery size")
    a.set_ylabel("candidates kept by eq. (5)")
    a.grid(alpha=0.3, which="both")
    a.legend(fontsize=7)
    for gate in dict.fromkeys(r["gate"] for r in reranked):
        at = [r for r in reranked if r["gate"] == gate]
        line, = b.plot([r["gallery_size"] for r in at], [r["rank1_after"] for r in at], "o-", label=f"{gate}: after")
        b.plot([r["gallery_size"] for r in at], [r["rank1_before"] for r in at], ":", color=line.get_color())
    b.set_xscale("log")
    b.set_xlabel("gallery size")
    b.set_ylabel("rank-1 [%] (dotted: before rejection)")
    b.set_ylim(0, 100)
    b.grid(alpha=0.3, which="both")
    if reranked:
        b.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def sweep_markdown(results: dict, unreadable, splits: int, seed: int) -> str:
    """Rank-1 per level and the relative drops per data set and method (experiment 1)."""
    if not results:
        return "No re-id data set found: the sweep did not run."
    out = [f"{splits} random identity splits (seed {seed}; a data set with a fixed split uses it), drawn "
           "once and used at every level; single shot, gallery camera 1, probe camera 2; probe and gallery "
           "down-sampled to the level (INTER_AREA) and brought back to the model input size "
           "(INTER_LINEAR); XQDA trained at full resolution. Rank-1 [%], mean ± std over splits; "
           "relative drop = 100 (r100 − r) / r100."]
    for name, r in results.items():
        levels = r["levels"]
        n_test = len(r["splits"][0])
        out += ["", f"**{name}** ({r['layout']} layout, {r['images']} images, {n_test} test identities per "
                f"split: one rank-1 miss is {100 / n_test:.1f} points)", "",
                _table(["method"] + [f"{level} %" for level in levels] + ["drop 100→50 [%]", "drop 100→25 [%]"],
                       [[m] + [f"{_f(r1[level])} ± {_f(r['rank1_std'][m][level])}" for level in levels] +
                        [_f(r["relative_drop"][m].get("100_to_50")), _f(r["relative_drop"][m].get("100_to_25"))]
                        for m, r1 in r["rank1"].items()])]
    if unreadable:
        out += ["", "Folders no reader takes (not swept): " + ", ".join(unreadable)]
    return "\n".join(out)


def sweep_plot(results: dict, path) -> None:
    """Rank-1 ± std versus resolution level, one line per data set and method."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, r in results.items():
        for m, r1 in r["rank1"].items():
            levels = [float(level) for level in r1]
            ax.errorbar(levels, list(r1.values()), yerr=list(r["rank1_std"][m].values()), marker="o", capsize=3,
                        label=f"{name}: {m}")
    ax.set(xlabel="resolution [% of the model input size]", ylabel="rank-1 [%]", ylim=(0, 100))
    ax.invert_xaxis()
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def candidate_rejection_markdown(rows: dict, gallery_size: int, mu_p: float, sigma_p: float, trials: int) -> str:
    """rank_wc and rank_monte_carlo per e (experiment 5)."""
    return "\n".join([
        f"Gallery and probe size {gallery_size}; heights from N({mu_p:g} m, {100 * sigma_p:g} cm). "
        "**rank_wc**: per person the worst-case rank ceil(s · p), p from eq. (6) at the person's true "
        "height (gate centred on the truth, no measurement noise); the CMC of those ranks; the first "
        "rank where it reaches 100 %. **rank_monte_carlo**: the same CMC from "
        f"{trials} simulated galleries whose probe height is measured with N(0, e) noise (candidates kept "
        "= ranks needed); 'true kept' is how often the 2e gate keeps the true person there.", "",
        _table(["e [cm]", "rank_wc (eq. 6, s · p)", "rank_monte_carlo (simulated, noise e)",
                "true kept, Monte Carlo [%]"],
               [[e, r["rank_wc"], r["rank_monte_carlo"], _f(r["true_kept_monte_carlo"])] for e, r in rows.items()])])


def rejection_cmc_plot(rows: dict, path) -> None:
    """Worst-case (eq. 6) and Monte-Carlo rejection CMCs per e."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for e, r in rows.items():
        ranks = np.arange(1, len(r["cmc_wc"]) + 1)
        line, = ax.step(ranks, r["cmc_wc"], where="post", label=f"e = {e} cm: worst case s · p")
        ax.step(ranks, r["cmc_monte_carlo"], ":", where="post", color=line.get_color(),
                label=f"e = {e} cm: Monte Carlo")
    ax.set(xlabel="rank", ylabel="people whose true match is within the rank [%]", ylim=(0, 101))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _pm(value, std) -> str:
    return _f(value) if std is None else f"{_f(value)} ± {_f(std)}"


def overlap_markdown(data: dict, config) -> str:
    """Rank-1 of each view alone, fused and height-gated across the overlap, both galleries (experiment 2)."""
    c = data["composition"]
    large = data["large_gallery"]
    boxes = ("the image detector's (the graph's `stereo` backend, its best detection per view; a view "
             "where it finds nobody counts as a miss)" if data["boxes"] == "detector" else
             "**the renderer's true boxes (ablation)**")
    systems = ("fisheye", "rectilinear", "multipath_no_height", "multipath")
    out = [
        f"Protocol: {c['pool']} fine-detail procedural identities (sim/textures.py `fine_detail_appearance`: "
        "shirt and trousers from small palettes of base colours, each patterned with stripes, checks or dots "
        "of a period of 2.5, 3.5, 5 or 7 px at 128 px person height, symmetric about the base colour, so a "
        "view that does not resolve the pattern sees a base colour many identities share), enrolled from the "
        "simulator as the graph enrols (rectilinear crops at 4 and 7 m as gallery images, the dewarped fisheye's "
        "crops there as the metric's other camera, the mean SGM height measured there as the gallery height "
        "the gate compares with; PKU identities get heights drawn from N(1.75, 0.07) m). "
        f"{data['splits']} random identity splits (seeds {config.seed}.."
        f"{config.seed + data['splits'] - 1}): {config.feature}+XQDA trained on one half, the other "
        f"{c['test']} are probed. Each identity is rendered once per distance (single shot: one frame, an "
        "articulated body at a random gait phase, up to 0.3 m beside the axis, its own stature from "
        "N(1.75, 0.07) m, 500 lx, exact calibration) and ranked in every split that tests it: "
        f"{data['trials_per_distance']} trials per distance. Boxes: {boxes}. Rank-1 [%], mean over the "
        "trials ± std over the splits.", "",
        f"**Gallery {data['gallery_size']}** (the test identities; the size of the PKU test half the other "
        "sections use). Probe px: mean box height; ratio: rectilinear / fisheye box height and area of the "
        "same trial; seen: trials with a box in that view [%]; height error: single-frame SGM height on the "
        "rectilinear box minus the true stature, mean ± std [cm].", "",
        _table(["distance [m]", "probe px fisheye", "probe px rect.", "ratio height", "ratio area",
                "seen fish. / rect. [%]", "fisheye alone", "rectilinear alone", "fused, no height gate",
                "fused + height gate", "overlap path [%]", "height error [cm]"],
               [[d, _f(r["probe_px_fisheye"], 0), _f(r["probe_px_rectilinear"], 0), _f(r["pixel_ratio_height"], 2),
                 _f(r["pixel_ratio_area"], 2), f"{_f(r['seen_fisheye'], 0)} / {_f(r['seen_rectilinear'], 0)}"] +
                [_pm(r[k], r[f"{k}_std"]) for k in systems] +
                [_f(r["overlap_path_share"], 0, 100),
                 "–" if r["height_error_mean_m"] is None else
                 f"{_f(r['height_error_mean_m'], 1, 100)} ± {_f(r['height_error_std_m'], 1, 100)}"]
                for d, r in data["distances"].items()]),
        "", f"**Gallery {large['gallery_size']}** (the {c['test']} test identities, the camera-01 images of "
        f"{c['pku']} PKU identities and {c['procedural']} procedural identities of the plain generator, enrolled "
        "with second-camera copies of their texture; none of them probed or trained on. Easier than 316 real "
        "people: neither kind looks like the rendered fine-detail probes). Same probes.", "",
        _table(["distance [m]", "fisheye alone", "rectilinear alone", "fused, no height gate", "fused + height gate"],
               [[d] + [_pm(r[k], r[f"{k}_std"]) for k in systems] for d, r in large["distances"].items()])]
    return "\n".join(out)


def overlap_plot(data: dict, path) -> None:
    """Rank-1 per system across the overlap, one panel per gallery size."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    for ax, block in zip(axes, (data, data["large_gallery"])):
        d = [float(k) for k in block["distances"]]
        for key, style in (("fisheye", "o-"), ("rectilinear", "s-"), ("multipath_no_height", "^:"),
                           ("multipath", "D-")):
            rows = list(block["distances"].values())
            std = [r[f"{key}_std"] or 0.0 for r in rows]
            ax.errorbar(d, [r[key] for r in rows], yerr=std, fmt=style, capsize=2,
                        label=_LABELS[key].replace("multipath", "fused") + (" + height gate" if key == "multipath"
                                                                            else ""))
        ax.set(xlabel="distance [m]", ylim=(0, 100), title=f"gallery {block['gallery_size']}")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("rank-1 [%]")
    axes[0].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def working_distance_markdown(data: dict, details: dict, config) -> str:
    """Per path the gallery-height distance and the rank-1-within-10-points distance (experiment 3)."""
    rows = [[view, _f(data[view]["gallery_height_m"]), _f(details[view]["near_rank1"]),
             ("≥ " if details[view]["open"] else "") + _f(data[view]["rank1_within_10_points_m"])]
            for view in ("fisheye", "rectilinear")]
    ratio = data["ratio_rectilinear_to_fisheye"]
    rows.append(["ratio rectilinear / fisheye", _f(ratio["gallery_height_m"], 2), "",
                 _f(ratio["rank1_within_10_points_m"], 2)])
    return "\n".join([
        "Per path: the distance at which the probe is still 128 px tall (the gallery resolution; from the "
        "measured probe heights, px ∝ 1/Z) and the distance up to which rank-1 stays within 10 points of its "
        "near value (best rank-1 where the probe is at least gallery height; linear interpolation; '≥': "
        "still within at the farthest distance tried). Same protocol and trials as the overlap section "
        f"(gallery of the test identities, {config.overlap_splits} splits), at every distance tried "
        f"({', '.join(f'{d:g}' for d in config.distances)} m). The fisheye path's boxes come from the stereo "
        "stage of the detector, which looks no farther than 12 m: beyond, the fisheye alone has no probe.",
        "", _table(["path", "gallery height reached up to [m]", "near rank-1 [%]", "rank-1 within 10 points up to [m]"],
                   rows)])
