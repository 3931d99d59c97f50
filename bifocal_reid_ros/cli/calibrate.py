"""bifocal_calibrate: rig calibration from chessboard image pairs or OpenCV corner files.

The fisheye is calibrated as a Mei camera (cv2.omnidir), the rectilinear as a pinhole
(or Mei with --rectilinear-model mei), then the stereo pose X_rectilinear = R X_fisheye + t.
With --camera (or --fisheye-only) one camera is calibrated alone.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from bifocal_reid_ros.cli.parser import ArgumentParser
from bifocal_reid_ros.rig import calibration as C
from bifocal_reid_ros.rig.rig import Rig, default_rig, load_rig, save_rig


def build_parser() -> ArgumentParser:
    """Return the argument parser of bifocal_calibrate."""
    p = ArgumentParser(prog="bifocal_calibrate", description=__doc__)
    src = p.add_argument_group("input (one of)")
    src.add_argument("--images", metavar="DIR", help="folder of fisheye_<s>.png / rectilinear_<s>.png pairs")
    src.add_argument("--fisheye-glob", metavar="GLOB", help="fisheye images (paired with the rectilinear "
                     "images in sorted order)")
    src.add_argument("--rectilinear-glob", metavar="GLOB", help="rectilinear images")
    src.add_argument("--corners", metavar="FILE", help="OpenCV FileStorage corner file (cv2.omnidir sample "
                     "format: objectPoints, imagePoints or imagePoints1/2 = fisheye/rectilinear, imageSize)")
    p.add_argument("--pattern", help="chessboard inner corners COLSxROWS, e.g. 9x6 (images)")
    p.add_argument("--square-size", type=float, help="chessboard square size [m] (images)")
    p.add_argument("--object-scale", type=float, default=1.0,
                   help="metres per object-point unit in a corner file (0.001 for mm)")
    p.add_argument("--camera", choices=C.CAMERAS, help="calibrate this camera only")
    p.add_argument("--fisheye-only", dest="camera", action="store_const", const="fisheye",
                   help="same as --camera fisheye")
    p.add_argument("--rectilinear-model", choices=("pinhole", "mei"), default="pinhole",
                   help="model of the rectilinear camera")
    p.add_argument("--min-views", type=int, default=5, help="fewest usable boards accepted")
    p.add_argument("-o", "--output", metavar="RIG", help="write the rig file (ROS 2 params YAML)")
    p.add_argument("--base-rig", metavar="RIG", help="rig file providing mounting, frame ids and, with "
                   "--camera, the other camera (default: the reference rig)")
    return p


def _load_views(args, cameras: tuple) -> C.BoardViews:
    sources = [s for s in ("images", "fisheye_glob", "rectilinear_glob", "corners") if getattr(args, s)]
    if args.corners:
        if len(sources) > 1:
            raise ValueError("--corners cannot be combined with --images or the globs")
        return C.views_from_corner_file(args.corners, args.object_scale, cameras[0])
    if not sources:
        raise ValueError("no input: give --images DIR, --fisheye-glob/--rectilinear-glob or --corners FILE")
    if args.images and len(sources) > 1:
        raise ValueError("--images cannot be combined with the globs")
    if args.pattern is None or args.square_size is None:
        raise ValueError("chessboard images need --pattern COLSxROWS and --square-size")
    pattern = C.parse_pattern(args.pattern)
    if args.images:
        names, fisheye, rectilinear = C.pair_image_folder(args.images)
        files = {"fisheye": fisheye, "rectilinear": rectilinear}
        if args.camera:  # one camera: its images need no partner
            files = {args.camera: sorted(Path(args.images).glob(f"{args.camera}_*.png"))}
            names = None
    else:
        files = {}
        for cam in cameras:
            pattern_text = getattr(args, f"{cam}_glob")
            if not pattern_text:
                raise ValueError(f"--{cam}-glob is required")
            files[cam] = C.expand_glob(pattern_text)
            if not files[cam]:
                raise ValueError(f"--{cam}-glob: no files match {pattern_text!r}")
        names = None
    return C.views_from_images({c: files[c] for c in cameras}, pattern, args.square_size, names)


def _camera_summary(name: str, cal: C.CameraCalibration, total: int) -> str:
    c = cal.camera
    k1, k2, p1, p2 = c.distortion
    return (f"{name} ({c.model}, {c.width}x{c.height}): {len(cal.views)}/{total} views, RMS {cal.rms:.3f} px\n"
            f"  fx {c.fx:.3f}  fy {c.fy:.3f}  cx {c.cx:.3f}  cy {c.cy:.3f}  xi {c.xi:.5f}\n"
            f"  k1 {k1:.6f}  k2 {k2:.6f}  p1 {p1:.6f}  p2 {p2:.6f}  "
            f"(centre focal length {c.central_fx:.2f} px)")


def _view_table(views: C.BoardViews, columns: dict) -> str:
    """Markdown table of per-view RMS [px]; '-' where a view was not used."""
    lines = ["| view | " + " | ".join(f"{k} RMS [px]" for k in columns) + " |",
             "|---|" + "---|" * len(columns)]
    lookup = {k: dict(zip(v.views.tolist(), v.view_rms)) for k, v in columns.items()}
    for i, name in enumerate(views.names):
        cells = [f"{lookup[k][i]:.3f}" if i in lookup[k] else "-" for k in columns]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run(args) -> str:
    """Calibrate as the options say; returns the report text (and writes the rig if asked)."""
    if args.min_views < 1:
        raise ValueError(f"--min-views must be >= 1, got {args.min_views}")
    cameras = (args.camera,) if args.camera else C.CAMERAS
    views = _load_views(args, cameras)
    missing = [c for c in cameras if c not in views.image_points]
    if missing:
        raise ValueError(f"{args.corners}: single-camera corner file; use --camera fisheye|rectilinear")
    base: Rig = load_rig(args.base_rig) if args.base_rig else default_rig()
    models = {"fisheye": "mei", "rectilinear": args.rectilinear_model}
    cals = {c: C.calibrate_camera(views, c, models[c], args.min_views, base.camera(c).frame_id) for c in cameras}
    report = [_camera_summary(c, cals[c], len(views.names)) for c in cameras]
    columns = dict(cals)
    rig_changes = {c: cals[c].camera for c in cameras}
    if not args.camera:
        stereo = C.calibrate_stereo(views, cals["fisheye"].camera, cals["rectilinear"].camera, args.min_views)
        rvec_deg = np.degrees(cv2.Rodrigues(stereo.rotation)[0].ravel())
        t = stereo.translation
        report.append(f"stereo: {len(stereo.views)} views, RMS {stereo.rms:.3f} px (both cameras, intrinsics "
                      f"fixed)\n  X_rectilinear = R X_fisheye + t: t [{t[0]:.5f}, {t[1]:.5f}, {t[2]:.5f}] m, "
                      f"baseline {np.linalg.norm(t):.5f} m, R as rotation vector "
                      f"[{rvec_deg[0]:.3f}, {rvec_deg[1]:.3f}, {rvec_deg[2]:.3f}] deg "
                      f"({math.degrees(np.linalg.norm(cv2.Rodrigues(stereo.rotation)[0])):.3f} deg)")
        columns["stereo"] = stereo
        rig_changes.update(rotation=stereo.rotation, translation=stereo.translation)
    report.append(_view_table(views, columns))
    if args.output:
        save_rig(dataclasses.replace(base, **rig_changes), args.output)
        report.append(f"wrote {args.output}")
    return "\n\n".join(report)


def main(argv=None) -> int:
    """Run the bifocal_calibrate command; return its exit code (0 on success, 2 when calibration fails)."""
    args = build_parser().parse_args(argv)
    try:
        print(run(args))
    except (ValueError, OSError) as exc:  # includes InsufficientViewsError and RigError
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except cv2.error as exc:
        message = str(exc).strip().splitlines()[-1]
        print(f"error: calibration failed in OpenCV: {message}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
