"""bifocal_sim: render a simulator scenario into a rosbag2 bag, publish it live, or preview one frame.

``bag`` writes what camera_node publishes in simulator mode (both images, CameraInfo, the
ground truth, and once at the start the rig's ``/tf_static`` from ``base_link``, recorded as
transient local so that a replay serves late subscribers too) without DDS, stamped with
scenario time: message stamps and bag timestamps are ``--start-time`` + t. ``live`` runs the
installed camera_node on the scenario; ROS arguments follow ``--ros-args`` as for any node,
e.g. ``--ros-args -r __ns:=/robot``.
"""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from bifocal_reid_ros.bags.scenario_bag import write_scenario_bag
from bifocal_reid_ros.bags.storage import STORAGES, BagError
from bifocal_reid_ros.capture.pair_source import simulated_scenario
from bifocal_reid_ros.cli.parser import ArgumentParser, positive_float, positive_int, split_ros_args
from bifocal_reid_ros.cli.progress import progress_bar
from bifocal_reid_ros.graph import NodeSpec
from bifocal_reid_ros.rig.rig import CAMERAS, rig_to_parameters
from bifocal_reid_ros.ros_io.image import encodings_from
from bifocal_reid_ros.sim.preview import preview_image
from bifocal_reid_ros.sim.render import renderer_for, scaled_rig


def _time(text: str) -> float:
    value = float(text)
    if not (value >= 0 and math.isfinite(value)):
        raise ValueError(text)
    return value


def build_parser() -> ArgumentParser:
    """Return the argument parser of bifocal_sim."""
    p = ArgumentParser(prog="bifocal_sim", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)

    def scenario_args(cmd):
        cmd.add_argument("scenario", help="scenario YAML (config/scenarios/)")
        cmd.add_argument("--dataset", metavar="DIR",
                         help="re-id data set (PKU layout) whose camera-02 images dress the procedural people, "
                         "as camera_node's sim.dataset does")

    bag = sub.add_parser("bag", help="render the scenario into a new bag (no DDS)")
    scenario_args(bag)
    bag.add_argument("-o", "--out", required=True, help="bag directory to create (must not exist)")
    bag.add_argument("--storage", choices=sorted(STORAGES), default="mcap", help="storage format")
    bag.add_argument("--scale", type=positive_float, default=1.0, metavar="F",
                     help="render a rig with both images resampled by F (e.g. 0.25 for small bags)")
    bag.add_argument("--frames", type=positive_int, metavar="N", help="only the first N frames")
    bag.add_argument("--encoding", choices=encodings_from("rgb8"), default="rgb8", help="image encoding")
    bag.add_argument("--start-time", type=_time, metavar="SEC",
                     help="stamp of scenario time 0 [s since the epoch]; default: now")
    bag.add_argument("--progress", action="store_true", help="progress bar even when stderr is no terminal")

    live = sub.add_parser("live", help="run camera_node on the scenario (exec)",
                          description="Replaces itself with the installed camera_node rendering the scenario "
                          "with its rig; arguments after --ros-args go to the node.")
    scenario_args(live)
    live.add_argument("--rate", type=positive_float, metavar="HZ", help="pair rate; default: the scenario's rate_hz")

    preview = sub.add_parser("preview", help="one frame, both views side by side with the true boxes")
    scenario_args(preview)
    preview.add_argument("--time", type=_time, required=True, metavar="T", help="scenario time [s]")
    preview.add_argument("-o", "--out", required=True, help="PNG file to write")
    preview.add_argument("--scale", type=positive_float, default=1.0, metavar="F", help="render a rig scaled by F")
    return p


def _folder_size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def _rig(rig, scale: float):
    return scaled_rig(rig, scale) if scale != 1.0 else rig


def _bag(args, scenario) -> int:
    rig = _rig(scenario.rig, args.scale)
    start = time.time() if args.start_time is None else args.start_time
    began = time.perf_counter()
    counts = write_scenario_bag(scenario, args.out, rig, args.storage, args.frames, args.encoding,
                                round(start * 1e9), progress_bar(args.progress),
                                _rig(scenario.advertised_rig, args.scale))
    seconds = time.perf_counter() - began
    frames = counts.get("/rectilinear/image_raw", 0)
    size = _folder_size(Path(args.out))
    print(f"{args.out}: {frames} frames ({rig.rectilinear.width}x{rig.rectilinear.height} {args.encoding}), "
          f"{sum(counts.values())} messages on {len(counts)} topics, {size / 1e6:.1f} MB, "
          f"{seconds:.2f} s ({frames / seconds:.2f} frames/s)")
    return 0


def live_argv(args, scenario, ros_args) -> list[str]:
    """camera_node's command line: the scenario, its rate and its rig, then the caller's ROS args."""
    params = {"sim.scenario": args.scenario, "sim.dataset": args.dataset or "",
              "rate_hz": args.rate or scenario.rate_hz, **rig_to_parameters(scenario.advertised_rig)}
    return NodeSpec("camera_node", params).argv() + ros_args


def _preview(args, scenario) -> int:
    if args.time > scenario.duration_s:
        print(f"error: --time {args.time:g} s is after the scenario's end ({scenario.duration_s:g} s)",
              file=sys.stderr)
        return 2
    rig = _rig(scenario.rig, args.scale)
    frame = renderer_for(rig, scenario.realism.sensor).render(scenario.state_at(args.time), scenario.lux,
                                                              np.random.default_rng(scenario.seed))
    image = preview_image(frame)
    if not cv2.imwrite(args.out, cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        print(f"error: cannot write {args.out} (a .png path in an existing folder?)", file=sys.stderr)
        return 1
    print(f"{args.out}: {image.shape[1]}x{image.shape[0]}, t = {args.time:g} s, "
          + ", ".join(f"{cam}: {len(frame.people[cam])} people" for cam in CAMERAS))
    return 0


def main(argv=None) -> int:
    """Run the bifocal_sim command; return its exit code (0 on success)."""
    argv, ros_args = split_ros_args(list(sys.argv[1:] if argv is None else argv))
    args = build_parser().parse_args(argv)
    if ros_args and args.command != "live":
        print("error: --ros-args only with 'live'", file=sys.stderr)
        return 2
    try:
        # ScenarioError names the file and key; a data set with too few identities is a ValueError.
        scenario = simulated_scenario(args.scenario, args.dataset)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    try:
        if args.command == "bag":
            return _bag(args, scenario)
        if args.command == "preview":
            return _preview(args, scenario)
        command = live_argv(args, scenario, ros_args)
    except (BagError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    sys.stdout.flush()
    os.execv(command[0], command)


if __name__ == "__main__":
    sys.exit(main())
