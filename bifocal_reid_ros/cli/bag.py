"""bifocal_bag: record, play and summarise rosbag2 bags (MCAP or sqlite3) without ros2cli (DESIGN.md s.8).

ROS arguments follow ``--ros-args`` as for any node, e.g. ``--ros-args -r __ns:=/robot``.
"""
from __future__ import annotations

import json
import sys
from datetime import datetime, timezone

from bifocal_reid_ros.bags.storage import STORAGES, BagError, bag_info
from bifocal_reid_ros.cli.parser import ArgumentParser, positive_float, positive_int


def _remap(text: str) -> tuple[str, str]:
    old, sep, new = text.partition(":=")
    if not sep or not old or not new:
        raise ValueError(text)
    return old, new


def build_parser() -> ArgumentParser:
    """Return the argument parser of bifocal_bag."""
    p = ArgumentParser(prog="bifocal_bag", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)

    rec = sub.add_parser("record", help="record topics into a new bag directory")
    rec.add_argument("out_dir", help="bag directory to create (must not exist)")
    rec.add_argument("--topics", nargs="+", default=[], metavar="TOPIC", help="topics to record")
    rec.add_argument("--all", action="store_true", help="record every topic that has a publisher")
    rec.add_argument("--storage", choices=sorted(STORAGES), default="mcap", help="storage format")
    rec.add_argument("--duration", type=positive_float, metavar="S",
                     help="stop when the bag spans S seconds (from the first message)")
    rec.add_argument("--max-messages", type=positive_int, metavar="N", help="stop after N messages")

    play = sub.add_parser("play", help="publish a bag with its original timing")
    play.add_argument("bag", help="bag directory, or a single .mcap/.db3 file")
    play.add_argument("--rate", type=positive_float, default=1.0, help="speed factor (2 = twice as fast)")
    play.add_argument("--loop", action="store_true", help="start again at the end")
    play.add_argument("--restamp", action="store_true",
                      help="with --loop: move the header stamps (and /clock) of each pass past the previous "
                           "pass, so nodes that require increasing stamps take every pass")
    play.add_argument("--stamp-offset", type=positive_float, default=0.0, metavar="S",
                      help="with --restamp: move every pass S seconds further (to continue after an earlier play)")
    play.add_argument("--clock", type=positive_float, nargs="?", const=40.0, metavar="HZ",
                      help="publish /clock with the bag time at HZ (default 40)")
    play.add_argument("--topics", nargs="+", metavar="TOPIC", help="play only these topics")
    play.add_argument("--remap", nargs="+", type=_remap, default=[], metavar="OLD:=NEW",
                      help="publish topic OLD under the name NEW")
    play.add_argument("--wait-for-subscribers", action="store_true",
                      help="start only when every played topic has a subscriber")

    info = sub.add_parser("info", help="duration, time range, topics, types and message counts")
    info.add_argument("bag", help="bag directory, or a single .mcap/.db3 file")
    info.add_argument("--format", choices=("text", "json"), default="text")
    return p


def _time(ns: int | None) -> str:
    if ns is None:
        return "-"
    stamp = datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).isoformat(timespec="milliseconds")
    return f"{stamp} ({ns / 1e9:.9f})"


def _print_info(summary: dict) -> None:
    width = max([len(t["name"]) for t in summary["topics"]] + [5])
    print(f"bag:       {summary['path']}\nstorage:   {summary['storage']}\n"
          f"duration:  {summary['duration_s']:.3f} s\nstart:     {_time(summary['start_ns'])}\n"
          f"end:       {_time(summary['end_ns'])}\nmessages:  {summary['message_count']}\ntopics:")
    for t in summary["topics"]:
        print(f"  {t['name']:<{width}}  {t['count']:>8}  {t['type']}")


def _warn_damage(bag) -> None:
    if bag.damage:
        print(f"warning: {bag.damage}", file=sys.stderr)


def main(argv=None) -> int:
    """Run the bifocal_bag command; return its exit code (0 on success)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = None
    if "--ros-args" in argv:
        split = argv.index("--ros-args")
        argv, ros_args = argv[:split], ["bifocal_bag", *argv[split:]]
    args = build_parser().parse_args(argv)
    try:
        if args.command == "info":
            summary = bag_info(args.bag)
            if summary["damage"]:
                print(f"warning: {summary['damage']}", file=sys.stderr)
            if args.format == "json":
                print(json.dumps(summary, indent=2))
            else:
                _print_info(summary)
            return 0
        from bifocal_reid_ros.bags import live  # rclpy only for the commands that need it
        if args.command == "record":
            if not args.topics and not args.all:
                print("error: give --topics TOPIC ... or --all", file=sys.stderr)
                return 2
            counts = live.record(args.out_dir, args.topics, args.all, args.storage, args.duration,
                                 args.max_messages, ros_args)
            print(f"recorded {sum(counts.values())} messages on {len(counts)} topics into {args.out_dir}")
            return 0
        count, seconds = live.play(args.bag, args.topics, dict(args.remap), args.rate, args.loop, args.clock,
                                   args.wait_for_subscribers, ros_args, on_open=_warn_damage, restamp=args.restamp,
                                   stamp_offset_s=args.stamp_offset)
        print(f"played {count} messages from {args.bag} in {seconds:.3f} s")
        return 0
    except BagError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
