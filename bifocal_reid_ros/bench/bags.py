"""Bag throughput at full resolution: two 1936x1216 rgb8 image topics (one frame pair = 14 MB).

Writing and reading are measured on files; recording and playback through DDS with the
player in this process and ``bifocal_bag record`` in a second one, once unthrottled (the
player's top speed and how much the recorder keeps of it) and once in real time at 30 Hz.
``python -m bifocal_reid_ros.bench.bags`` prints the result (run inside the ROS environment).
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bifocal_reid_ros.bags import live
from bifocal_reid_ros.bags.storage import BagReader, read_bag, typestore, write_bag

WIDTH, HEIGHT, RATE_HZ = 1936, 1216, 30.0
TOPICS = ("/bench/fisheye/image_raw", "/bench/rectilinear/image_raw")
UNTHROTTLED = 1e6   # playback rate factor that leaves no waiting between messages


def _pairs(count: int):
    store = typestore().types
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, HEIGHT * WIDTH * 3, dtype=np.uint8) for _ in TOPICS]
    for i in range(count):
        stamp = int(1e18 + i * 1e9 / RATE_HZ)
        header = store["std_msgs/msg/Header"](
            stamp=store["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id="cam")
        for topic, frame in zip(TOPICS, frames):
            yield topic, "sensor_msgs/msg/Image", stamp, store["sensor_msgs/msg/Image"](
                header=header, height=HEIGHT, width=WIDTH, encoding="rgb8", is_bigendian=0, step=WIDTH * 3,
                data=frame)


def _record_while_playing(source: Path, out: Path, rate: float) -> dict:
    recorder = subprocess.Popen([sys.executable, "-m", "bifocal_reid_ros.cli.bag", "record", str(out),
                                 "--topics", *TOPICS], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        count, seconds = live.play(source, rate=rate, wait_for_subscribers=True)
        time.sleep(0.5)  # the last frames in flight
    finally:
        recorder.send_signal(signal.SIGINT)
        _, errors = recorder.communicate(timeout=60)
    if recorder.returncode != 0:
        raise RuntimeError(f"bifocal_bag record failed: {errors.decode(errors='replace')[-500:]}")
    with BagReader(out) as bag:
        recorded = min(t.count for t in bag.topics()) if len(bag.topics()) == len(TOPICS) else 0
        first, last = bag.time_range() or (0, 0)
    sent = count // len(TOPICS)
    return {"play_pairs_per_s": sent / seconds if seconds else float("nan"),
            "recorded_fraction": recorded / sent if sent else 0.0,
            "record_pairs_per_s": (recorded - 1) / ((last - first) / 1e9) if recorded > 1 else float("nan")}


def bench_bag(pairs: int = 60) -> dict:
    """Pairs per second for writing, reading, playing and recording ``pairs`` full-size pairs."""
    with tempfile.TemporaryDirectory(prefix="bifocal_bench_bag_") as tmp:
        source = Path(tmp) / "source"
        messages = list(_pairs(pairs))
        start = time.perf_counter()
        write_bag(source, messages)
        write_s = time.perf_counter() - start
        start = time.perf_counter()
        read = sum(1 for _ in read_bag(source))
        read_s = time.perf_counter() - start
        result = {"pairs": pairs, "size": (WIDTH, HEIGHT), "encoding": "rgb8",
                  "write_pairs_per_s": pairs / write_s, "read_pairs_per_s": read / len(TOPICS) / read_s,
                  "unthrottled": _record_while_playing(source, Path(tmp) / "fast", UNTHROTTLED),
                  f"realtime_{RATE_HZ:g}hz": _record_while_playing(source, Path(tmp) / "realtime", 1.0)}
    return result


if __name__ == "__main__":
    print(json.dumps(bench_bag(), indent=2))
