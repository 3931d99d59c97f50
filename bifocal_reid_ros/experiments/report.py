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
