"""bifocal_tables: working distances and stereo/height precision tables and plots (DESIGN.md s.3)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from bifocal_reid_ros.cli.parser import ArgumentParser
from bifocal_reid_ros.rig import precision as P


def _float_list(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError(f"expected at least one number, got {text!r}")
    return values


def build_parser() -> ArgumentParser:
    """Return the argument parser of bifocal_tables."""
    p = ArgumentParser(prog="bifocal_tables", description=__doc__)
    a = p.add_argument
    a("--focal-px", type=float, default=853.0, help="focal length after rectification [px] (5 mm / 5.86 um)")
    a("--baseline", type=float, default=0.21, help="stereo baseline B [m]")
    a("--width", type=int, default=1936, help="image width [px]")
    a("--height", type=int, default=1216, help="image height [px]")
    a("--ppx", type=float, default=None, help="principal point x [px] (default: image centre)")
    a("--ppy", type=float, default=None, help="principal point y [px] (default: image centre)")
    a("--pixel-pitch-um", type=float, default=5.86, help="pixel pitch p [um]")
    a("--focal-lengths-mm", type=_float_list, default=[4, 5, 6, 7, 8, 9, 10, 11, 12],
      help="lens focal lengths for the working-distance table [mm]")
    a("--person-height", type=float, default=1.75, help="reference person height h_pW [m]")
    a("--gallery-height-px", type=float, default=128, help="gallery person height h_pI [px]")
    a("--depths", type=_float_list, default=[2, 5, 10, 15, 20], help="depths Z for precision tables [m]")
    a("--parallax-depths", type=_float_list, default=[7, 8, 9, 10], help="depths for the parallax table [m]")
    a("--resolve-cm", type=_float_list, default=[1, 2, 5, 10], help="depth steps to resolve [cm]")
    a("--sigma-m", type=_float_list, default=[0.25, 0.5, 1.0], help="matching errors sigma_m [px]")
    a("--sigma-x", type=float, default=1.0, help="image x localisation error [px]")
    a("--sigma-y", type=float, default=1.0, help="image y localisation error [px]")
    a("--pitches", type=_float_list, default=[0, 10, 45, 65, 90],
      help="camera pitches toward the ground [deg]")
    a("--reference-depth", type=float, default=10.0, help="depth for the height-vs-pitch plot [m]")
    a("--population-mean", type=float, default=1.75, help="population height mean mu_P [m]")
    a("--population-sigma", type=float, default=0.07, help="population height sigma_P [m]")
    a("--gallery-size", type=int, default=316, help="gallery size s")
    a("--errors-cm", type=_float_list, default=[1, 2, 5, 10, 20], help="height precisions e [cm]")
    a("--trials", type=int, default=2000, help="simulation trials per e")
    a("--seed", type=int, default=0, help="random seed of the simulation")
    a("--format", choices=("markdown", "json"), default="markdown", help="stdout format")
    a("--plots", type=Path, default=None, metavar="DIR", help="also write PNG plots into DIR")
    return p


def _principal_point_and_border(args) -> tuple[float, float, float, float]:
    """(ppx, ppy, x, y): principal point and the image corner farthest from it."""
    ppx = args.width / 2.0 if args.ppx is None else args.ppx
    ppy = args.height / 2.0 if args.ppy is None else args.ppy
    x = 0.0 if ppx > args.width - ppx else float(args.width)
    y = 0.0 if ppy > args.height - ppy else float(args.height)
    return ppx, ppy, x, y


def compute(args) -> tuple[dict, dict]:
    """All tables as lists of row dicts, plus the simulated CMC curves keyed by e [m].

    candidate_rejection: ``rank_wc`` is where the CMC of the per-person worst-case ranks s · p
    (eq. 6, a population of ``gallery_size`` heights) reaches 100 %; ``rank_monte_carlo`` the
    same for the simulation with measurement noise of sigma e (``simulate_rejection_cmc``).
    """
    ppx, ppy, border_x, border_y = _principal_point_and_border(args)
    f_mm = np.array(args.focal_lengths_mm)
    wd = P.working_distance(f_mm, args.pixel_pitch_um, args.person_height, args.gallery_height_px)
    fov = P.horizontal_fov_deg(f_mm, args.width, args.pixel_pitch_um)
    tables = {"working_distance": [
        {"focal_mm": float(f), "hfov_deg": float(h), "Z_m": float(z)} for f, h, z in zip(f_mm, fov, wd)]}

    tables["parallax"] = [
        {"Z_m": z, "resolve_m": r / 100.0,
         "sigma_m_px": float(P.parallax_sigma_for_depth_step(z, args.focal_px, args.baseline, r / 100.0))}
        for z in args.parallax_depths for r in args.resolve_cm]

    rows = []
    for sm in args.sigma_m:
        sx, sy, sz = P.point_sigmas(border_x, border_y, np.array(args.depths), args.focal_px,
                                    args.baseline, sm, ppx, ppy, args.sigma_x, args.sigma_y)
        rows += [{"sigma_m_px": sm, "Z_m": z, "sigma_X_m": float(a), "sigma_Y_m": float(b),
                  "sigma_Z_m": float(c)} for z, a, b, c in zip(args.depths, sx, sy, sz)]
    tables["precision_border"] = rows

    rows = []
    for pitch in args.pitches:
        for sm in args.sigma_m:
            best, worst = P.height_sigma_cases(np.array(args.depths), args.focal_px, args.baseline, sm,
                                               pitch, args.height, ppy, args.sigma_y)
            rows += [{"pitch_deg": pitch, "sigma_m_px": sm, "Z_m": z, "best_m": float(b), "worst_m": float(w)}
                     for z, b, w in zip(args.depths, best, worst)]
    tables["height_precision"] = rows

    curves, rows = {}, []
    for e_cm in args.errors_cm:
        sim = P.simulate_rejection_cmc(e_cm / 100.0, args.gallery_size, args.population_mean,
                                       args.population_sigma, args.trials, args.seed)
        _, worst_case = P.worst_case_rank_cmc(e_cm / 100.0, args.gallery_size, args.population_mean,
                                              args.population_sigma, args.seed)
        curves[e_cm / 100.0] = sim.cmc
        rows.append({"e_m": e_cm / 100.0, "gallery_size": args.gallery_size,
                     "rank_wc": P.first_full_rank(worst_case), "rank_monte_carlo": sim.rank_100,
                     "rejected_fraction": sim.rejected_fraction})
    tables["candidate_rejection"] = rows
    return tables, curves


def _markdown(title: str, rows: list[dict]) -> str:
    keys = list(rows[0])
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = [f"## {title}", "", "| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_plots(directory: Path, args, curves: dict) -> list[Path]:
    """Depth/precision curves, height precision vs pitch and the rejection CMC as PNGs."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory.mkdir(parents=True, exist_ok=True)
    ppx, ppy, border_x, border_y = _principal_point_and_border(args)
    z = np.linspace(min(args.depths), max(args.depths), 200)
    written = []

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for sm in args.sigma_m:
        sx, sy, sz = P.point_sigmas(border_x, border_y, z, args.focal_px, args.baseline, sm, ppx, ppy,
                                    args.sigma_x, args.sigma_y)
        line, = ax.plot(z, sz, label=f"sigma_Z, sigma_m={sm:g} px")
        ax.plot(z, sx, "--", color=line.get_color(), label=f"sigma_X (border), sigma_m={sm:g} px")
        ax.plot(z, sy, ":", color=line.get_color(), label=f"sigma_Y (border), sigma_m={sm:g} px")
    ax.set(xlabel="depth Z [m]", ylabel="standard deviation [m]",
           title=f"Stereo precision, f={args.focal_px:g} px, B={args.baseline:g} m")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    written.append(directory / "precision_vs_depth.png")

    pitch = np.linspace(0.0, 90.0, 91)
    fig2, ax2 = plt.subplots(figsize=(7, 4.5))
    for sm in args.sigma_m:
        best, worst = P.height_sigma_cases(args.reference_depth, args.focal_px, args.baseline, sm, pitch,
                                           args.height, ppy, args.sigma_y)
        line, = ax2.plot(pitch, best, label=f"best case, sigma_m={sm:g} px")
        ax2.plot(pitch, worst, "--", color=line.get_color(), label=f"worst case, sigma_m={sm:g} px")
    ax2.set(xlabel="pitch [deg]", ylabel="height sigma [m]",
            title=f"Height precision at Z={args.reference_depth:g} m")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=7)
    written.append(directory / "height_precision_vs_pitch.png")

    fig3, ax3 = plt.subplots(figsize=(7, 4.5))
    ranks = np.arange(1, args.gallery_size + 1)
    for e, cmc in curves.items():
        ax3.step(ranks, 100.0 * cmc, where="post", label=f"e = {100 * e:g} cm")
    ax3.set(xlabel="ranks kept", ylabel="trials needing at most this many ranks [%]",
            title=f"Candidate rejection by height, s={args.gallery_size}")
    ax3.grid(True, alpha=0.3)
    ax3.legend()
    written.append(directory / "rejection_cmc.png")

    for figure, path in zip((fig, fig2, fig3), written):
        figure.tight_layout()
        figure.savefig(path, dpi=120)
        plt.close(figure)
    return written


def _validate(args) -> None:
    positive = {"--focal-px": args.focal_px, "--baseline": args.baseline, "--width": args.width,
                "--height": args.height, "--pixel-pitch-um": args.pixel_pitch_um,
                "--person-height": args.person_height, "--gallery-height-px": args.gallery_height_px,
                "--reference-depth": args.reference_depth, "--population-sigma": args.population_sigma,
                "--gallery-size": args.gallery_size, "--trials": args.trials}
    lists = {"--focal-lengths-mm": args.focal_lengths_mm, "--depths": args.depths,
             "--parallax-depths": args.parallax_depths, "--resolve-cm": args.resolve_cm,
             "--errors-cm": args.errors_cm}
    for name, value in positive.items():
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")
    for name, values in lists.items():
        if any(not np.isfinite(v) or v <= 0 for v in values):
            raise ValueError(f"{name} must be > 0, got {values!r}")
    non_negative = {"--sigma-m": args.sigma_m, "--sigma-x": [args.sigma_x], "--sigma-y": [args.sigma_y]}
    for name, values in non_negative.items():
        if any(not np.isfinite(v) or v < 0 for v in values):
            raise ValueError(f"{name} must be >= 0, got {values!r}")


def main(argv=None) -> int:
    """Run the bifocal_tables command; return its exit code (0 on success, 2 for bad arguments or files)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _validate(args)
        tables, curves = compute(args)
        plots = write_plots(args.plots, args, curves) if args.plots else []
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.format == "json":
        print(json.dumps(tables, indent=1))
    else:
        titles = {"working_distance": "Working distance (gallery height reached)",
                  "parallax": "Matching precision needed to resolve a depth step",
                  "precision_border": "3D precision at the image border",
                  "height_precision": "Height precision (best: head at principal point, worst: at border)",
                  "candidate_rejection": "Candidate rejection by height: rank where the CMC reaches 100 % "
                                         "(rank_wc: s · p of eq. (6) per person; rank_monte_carlo: simulated "
                                         "with measurement noise e)"}
        print("\n".join(_markdown(titles[k], rows) for k, rows in tables.items()))
    for path in plots:
        print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
