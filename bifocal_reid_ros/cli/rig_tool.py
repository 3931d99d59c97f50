"""bifocal_rig: inspect, validate, import (Kalibr) and export (CameraInfo YAML) the rig file."""
from __future__ import annotations

import sys
from pathlib import Path

from bifocal_reid_ros.cli.parser import ArgumentParser
from bifocal_reid_ros.rig.camera_info import write_camera_info
from bifocal_reid_ros.rig.kalibr import load_kalibr
from bifocal_reid_ros.rectify.stereo_rectify import raw_camera_info_fields
from bifocal_reid_ros.rig.rig import CAMERAS, Mounting, default_rig, load_rig, save_rig

# A 180 deg fisheye lens images nothing beyond 90 deg from its axis, whatever the model says.
_FISHEYE_MAX_INCIDENCE_DEG = 90.0


def _summary(rig) -> str:
    lines = []
    for name in CAMERAS:
        c = rig.camera(name)
        h, v = c.field_of_view_deg()
        line = (f"{name}: {c.model} {c.width}x{c.height} fx={c.fx:.2f} fy={c.fy:.2f} cx={c.cx:.2f} "
                f"cy={c.cy:.2f} xi={c.xi:.6g} distortion={list(c.distortion)} frame={c.frame_id}\n"
                f"  centre focal {c.central_fx:.2f} px, fov {h:.1f} x {v:.1f} deg")
        if c.model == "mei":
            h90, v90 = c.field_of_view_deg(_FISHEYE_MAX_INCIDENCE_DEG)
            line += f" (within {_FISHEYE_MAX_INCIDENCE_DEG:.0f} deg of the axis: {h90:.1f} x {v90:.1f} deg)"
        line += f", working distance (128 px, 1.75 m) {c.working_distance_m():.2f} m"
        lines.append(line)
    t = rig.translation
    lines.append(f"baseline: {rig.baseline_m:.4f} m, fisheye in rectilinear t = [{t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}] m")
    lines.append(f"mounting: height {rig.mounting.height_m:.2f} m, pitch {rig.mounting.pitch_deg:.1f} deg")
    return "\n".join(lines)


def _show(args) -> int:
    print(_summary(load_rig(args.rig)))
    return 0


def _validate(args) -> int:
    load_rig(args.rig)
    print(f"{args.rig}: ok")
    return 0


def _import_kalibr(args) -> int:
    mounting = Mounting(args.height_m, args.pitch_deg)
    rig = load_kalibr(args.camchain, fisheye=args.fisheye, mounting=mounting)
    save_rig(rig, args.output)
    print(f"wrote {args.output}")
    return 0


def _export_camera_info(args) -> int:
    rig = load_rig(args.rig)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    # R and P of the stereo pair carry the pose between the cameras, as camera_node publishes them.
    stereo = raw_camera_info_fields(rig)
    for name in CAMERAS:
        path = out / f"{name}.yaml"
        write_camera_info(rig.camera(name), path, name, {k: stereo[name][k] for k in ("r", "p")})
        print(f"wrote {path}")
    return 0


def build_parser() -> ArgumentParser:
    """Return the argument parser of bifocal_rig."""
    p = ArgumentParser(prog="bifocal_rig", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)
    s = sub.add_parser("show", help="print a summary of the rig file")
    s.add_argument("rig")
    s.set_defaults(func=_show)
    s = sub.add_parser("validate", help="check the rig file; exit 1 with the offending key if invalid")
    s.add_argument("rig")
    s.set_defaults(func=_validate)
    s = sub.add_parser("import-kalibr", help="convert a Kalibr camchain YAML to a rig file")
    s.add_argument("camchain")
    s.add_argument("-o", "--output", required=True, help="rig file to write")
    s.add_argument("--fisheye", choices=["cam0", "cam1"], default=None,
                   help="which camera is the fisheye (default: the one with camera_model omni)")
    mount = default_rig().mounting
    s.add_argument("--height-m", type=float, default=mount.height_m, help="mounting height [m]")
    s.add_argument("--pitch-deg", type=float, default=mount.pitch_deg, help="mounting pitch toward the ground [deg]")
    s.set_defaults(func=_import_kalibr)
    s = sub.add_parser("export-camera-info", help="write fisheye.yaml and rectilinear.yaml (CameraInfo, R and P "
                       "of the stereo pair) to a folder")
    s.add_argument("rig")
    s.add_argument("-o", "--output", required=True, help="output folder")
    s.set_defaults(func=_export_camera_info)
    return p


def main(argv=None) -> int:
    """Run the bifocal_rig command; return its exit code (1 for an invalid or unreadable rig)."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, OSError) as exc:  # RigError included
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
