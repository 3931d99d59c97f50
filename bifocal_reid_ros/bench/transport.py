"""Image transport between processes: two 1936x1216 streams (rgb8 + mono8) at 30 Hz.

Measures received rate, latency (receive time - header stamp; one host, one clock) and
CPU per process, with the project's Fast DDS profile and with Fast DDS built-in defaults.
"""
import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import time

import numpy as np

from bifocal_reid_ros.reliability.procstats import cpu_s
from bifocal_reid_ros.ros_io.image import ENCODINGS, array_to_image, image_to_array
from bifocal_reid_ros.ros_io.sync import stamp_seconds

WIDTH, HEIGHT = 1936, 1216
# The smaller frame goes out first: both carry the tick's stamp, so the second one's latency
# includes the first one's publish time.
STREAMS = {"bench/mono8": "mono8", "bench/rgb8": "rgb8"}
MODULE = "bifocal_reid_ros.bench.transport"


def publish(rate_hz: float, seconds: float) -> None:
    """Publish both streams at ``rate_hz`` with one stamp per tick (the publisher process)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header

    from bifocal_reid_ros.ros_io.qos import PUBLISHER
    rclpy.init()
    node = rclpy.create_node("bench_publisher")
    rng = np.random.default_rng(0)
    frames = {t: rng.integers(0, 256, (HEIGHT, WIDTH, 3) if e == "rgb8" else (HEIGHT, WIDTH), dtype=np.uint8)
              for t, e in STREAMS.items()}
    pubs = {t: node.create_publisher(Image, t, PUBLISHER) for t in STREAMS}

    def tick():
        header = Header(stamp=node.get_clock().now().to_msg(), frame_id="bench")
        for topic, encoding in STREAMS.items():
            pubs[topic].publish(array_to_image(frames[topic], encoding, header))

    node.create_timer(1.0 / rate_hz, tick)
    end = time.monotonic() + seconds
    try:
        while rclpy.ok() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    node.destroy_node()
    rclpy.try_shutdown()


def measure(profile: bool, rate_hz: float = 30.0, seconds: float = 8.0, warmup: float = 3.0) -> dict:
    """One run: publisher and subscriber processes; stats over the steady state."""
    env = dict(os.environ)
    if not profile:
        env.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
    result = subprocess.run([sys.executable, "-m", MODULE, "--subscribe", "--rate", str(rate_hz),
                             "--seconds", str(seconds), "--warmup", str(warmup)],
                            env=env, capture_output=True, text=True, timeout=seconds + warmup + 60)
    if result.returncode != 0:
        raise RuntimeError(f"transport bench subscriber failed: {result.stderr[-2000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def subscribe(rate_hz: float, seconds: float, warmup: float) -> dict:
    """Receive the publisher's streams for ``seconds`` after ``warmup``; return CPU use, rates and latencies."""
    import rclpy
    from sensor_msgs.msg import Image

    from bifocal_reid_ros.ros_io.qos import SENSOR_SUBSCRIBER
    publisher = subprocess.Popen([sys.executable, "-m", MODULE, "--publish", "--rate", str(rate_hz),
                                  "--seconds", str(seconds + warmup + 5)])
    rclpy.init()
    node = rclpy.create_node("bench_subscriber")
    received = {t: [] for t in STREAMS}

    def callback(topic, msg):
        now = time.time()
        image_to_array(msg)
        stamp = stamp_seconds(msg.header.stamp)
        received[topic].append((time.monotonic(), now - stamp))

    for topic in STREAMS:
        node.create_subscription(Image, topic, lambda m, t=topic: callback(t, m), SENSOR_SUBSCRIBER)
    start = time.monotonic()
    while time.monotonic() - start < warmup:
        rclpy.spin_once(node, timeout_sec=0.05)
    for samples in received.values():
        samples.clear()
    cpu0 = {"publisher": cpu_s(publisher.pid), "subscriber": cpu_s(os.getpid())}
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        rclpy.spin_once(node, timeout_sec=0.05)
    elapsed = time.monotonic() - t0
    cpu = {"publisher": cpu_s(publisher.pid), "subscriber": cpu_s(os.getpid())}
    publisher.send_signal(signal.SIGINT)
    publisher.wait(timeout=10)
    node.destroy_node()
    rclpy.try_shutdown()
    out = {"cpu_percent": {k: 100.0 * (cpu[k] - cpu0[k]) / elapsed for k in cpu}}
    for topic, samples in received.items():
        latency = sorted(lat * 1000 for _, lat in samples)
        out[STREAMS[topic]] = {
            "rate_hz": len(samples) / elapsed,
            "latency_p50_ms": float(np.percentile(latency, 50)) if latency else float("nan"),
            "latency_p95_ms": float(np.percentile(latency, 95)) if latency else float("nan"),
        }
    return out


def conversion_costs(repeats: int = 15) -> dict:
    """Median ms per 1936x1216 frame: message -> array (receive) and array -> message (publish)."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image
    rng = np.random.default_rng(1)
    costs = {}
    for encoding, (dtype, channels) in ENCODINGS.items():
        shape = (HEIGHT, WIDTH) if channels == 1 else (HEIGHT, WIDTH, channels)
        pixels = (rng.random(shape) * 200).astype(dtype)
        received = deserialize_message(serialize_message(array_to_image(pixels, encoding)), Image)
        to_msg, to_array = [], []
        for _ in range(repeats):
            t = time.perf_counter()
            array_to_image(pixels, encoding)
            to_msg.append(time.perf_counter() - t)
            t = time.perf_counter()
            image_to_array(received)
            to_array.append(time.perf_counter() - t)
        costs[encoding] = {"publish_ms": 1000 * statistics.median(to_msg),
                           "receive_ms": 1000 * statistics.median(to_array)}
    return costs


# The graph's image hops at the reference resolution (config/graph.yaml): topic -> (width,
# height, encoding). Their subscriber counts come from the running graph (bench/graph.py).
GRAPH_IMAGE_HOPS = {
    "fisheye/image_raw": (1936, 1216, "rgb8"), "rectilinear/image_raw": (1936, 1216, "rgb8"),
    "fisheye/dewarped/image": (1280, 960, "rgb8"),
    "stereo/fisheye/image_rect": (968, 608, "mono8"), "stereo/rectilinear/image_rect": (968, 608, "mono8"),
}


def hop_costs(subscribers: dict[str, int], repeats: int = 9) -> dict:
    """Measure what rclpy costs per image message on each hop.

    Median ms of what rclpy does per image message on each hop, in any process layout (rclpy
    has no intra-process path: a composed graph serialises and deserialises the same way):
    publish = array -> Image + serialise (rclpy's publish converts to C and to CDR), take =
    deserialise into a Python Image (its data copied into an array.array) + the array view.
    ``per_frame_ms``: one publish plus one take per subscriber, over every hop.
    """
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image

    from bifocal_reid_ros.bench.timing import median_ms
    rng = np.random.default_rng(2)
    hops, total = {}, 0.0
    for topic, (width, height, encoding) in GRAPH_IMAGE_HOPS.items():
        channels = ENCODINGS[encoding][1]
        pixels = rng.integers(0, 256, (height, width, channels) if channels > 1 else (height, width), dtype=np.uint8)
        wire = serialize_message(array_to_image(pixels, encoding))
        publish_ms = median_ms(lambda: serialize_message(array_to_image(pixels, encoding)), repeats)
        take_ms = median_ms(lambda: image_to_array(deserialize_message(wire, Image)), repeats)
        count = subscribers.get(topic, 0)
        hops[topic] = {"image": f"{width}x{height} {encoding}", "mb": round(len(wire) / 1e6, 2),
                       "subscribers": count, "publish_ms": publish_ms, "take_ms": take_ms}
        total += publish_ms + count * take_ms
    return {"hops": hops, "per_frame_ms": total}


def run(runs: int = 3, seconds: float = 8.0) -> dict:
    """Median over ``runs`` of each configuration, plus conversion costs."""
    results = {}
    for name, profile in (("profile", True), ("builtin", False)):
        samples = [measure(profile, seconds=seconds) for _ in range(runs)]
        merged = {"cpu_percent": {p: statistics.median(s["cpu_percent"][p] for s in samples)
                                  for p in ("publisher", "subscriber")}}
        for encoding in STREAMS.values():
            merged[encoding] = {k: statistics.median(s[encoding][k] for s in samples)
                                for k in samples[0][encoding]}
        results[name] = merged
    results["conversion"] = conversion_costs()
    return results


def main(argv=None) -> int:
    """Run the transport benchmark, or its publisher or subscriber half; return 0."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--publish", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--subscribe", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--rate", type=float, default=30.0)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--warmup", type=float, default=3.0)
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args(argv)
    if args.publish:
        publish(args.rate, args.seconds)
    elif args.subscribe:
        print(json.dumps(subscribe(args.rate, args.seconds, args.warmup)))
    else:
        print(json.dumps(run(args.runs, args.seconds), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
