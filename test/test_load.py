"""Load over real DDS: stereo pairs at 4x the rate disparity_node can match them, for ~15 s.

Bounded queues (best-effort subscriber depth, reliable publisher depth 2) mean frames are
dropped, not queued: latency stays bounded and flat, memory stays flat, and the outputs
carry recent stamps (the newest frames win)."""
import threading
import time

import numpy as np
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header
from stereo_msgs.msg import DisparityImage

from bifocal_reid_ros.reliability.procstats import growth, rss_kib
from bifocal_reid_ros.ros_io.image import array_to_image
from bifocal_reid_ros.ros_io.qos import PUBLISHER, SENSOR_SUBSCRIBER

import test_disparity_node as disparity_t

W, H = 320, 240
LOAD_S = 15.0


class Latencies:
    """(stamp, wall-clock latency) of every output; stamps are the publisher's wall time."""

    def __init__(self):
        self.items, self._lock = [], threading.Lock()

    def __call__(self, msg):
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        with self._lock:
            self.items.append((stamp, time.time() - stamp))

    def since(self, t):
        with self._lock:
            return [lat for stamp, lat in self.items if stamp >= t]


class Pairs:
    """Plays dewarp_node: rectified pairs + infos stamped with the wall time of publication."""

    def __init__(self, ros, size):
        self.pubs = {cam: (ros.node.create_publisher(Image, f"stereo/{cam}/image_rect", PUBLISHER),
                           ros.node.create_publisher(CameraInfo, f"stereo/{cam}/camera_info", PUBLISHER))
                     for cam in ("rectilinear", "fisheye")}
        self.infos = disparity_t.rectified_infos()
        for info in self.infos.values():
            info.height, info.width = size

    def publish(self, images):
        now = time.time()
        header = Header(frame_id=disparity_t.FRAME)
        header.stamp.sec, header.stamp.nanosec = int(now), int((now % 1) * 1e9)
        for cam, (image_pub, info_pub) in self.pubs.items():
            info = self.infos[cam]
            info.header = header
            info_pub.publish(info)
            image_pub.publish(array_to_image(images[cam], "mono8", header))


def publish_for(publisher, images, rate_hz, seconds):
    period, start, sent = 1.0 / rate_hz, time.monotonic(), 0
    while time.monotonic() - start < seconds:
        publisher.publish(images)
        sent += 1
        time.sleep(max(0.0, start + sent * period - time.monotonic()))
    return sent


def test_four_times_overload_keeps_latency_and_memory_bounded_and_newest_frames_win(ros):
    node = ros.start("disparity_node", params=disparity_t.SMALL, remaps=disparity_t.REMAPS)
    latencies = Latencies()
    ros.node.create_subscription(DisparityImage, "stereo/disparity", latencies, SENSOR_SUBSCRIBER)
    publisher = Pairs(ros, (H, W))
    images = disparity_t.pair((H, W))
    # Warm-up at a rate the node can follow: its per-pair latency L0.
    deadline = time.monotonic() + 30
    while len(latencies.items) < 6 and time.monotonic() < deadline:
        publisher.publish(images)
        ros.wait_for(lambda: False, 0.5, process=node)
    assert len(latencies.items) >= 6, node.output()
    l0 = float(np.median([lat for _, lat in latencies.items[-4:]]))
    rate = min(4.0 / l0, 120.0)

    start = time.time()
    rss = []
    sampler_stop = threading.Event()

    def sample_rss():
        while not sampler_stop.wait(1.0):
            rss.append(rss_kib(node.popen.pid))
    sampler = threading.Thread(target=sample_rss, daemon=True)
    sampler.start()
    sent = publish_for(publisher, images, rate, LOAD_S)
    last_sent = time.time()
    time.sleep(1.0)
    sampler_stop.set()
    sampler.join()
    assert node.returncode is None, node.output()

    during = latencies.since(start)
    received = len(during)
    assert received >= 5, (received, sent, node.output())
    assert received < 0.6 * sent, f"not overloaded: {received} of {sent} pairs matched at {rate:.1f} Hz"
    third = max(1, received // 3)
    first, last = np.median(during[:third]), np.median(during[-third:])
    p95 = float(np.percentile(during, 95))
    bound = 8 * l0 + 0.3  # a few frames of queue (QoS depth) at the node's own pace
    print(f"L0 {l0 * 1000:.0f} ms, {rate:.1f} Hz, {received}/{sent} matched, latency first/last third "
          f"{first * 1000:.0f}/{last * 1000:.0f} ms, p95 {p95 * 1000:.0f} ms, RSS {rss[2]}->{rss[-1]} kB")
    assert p95 < bound, (p95, bound)
    assert last < 1.5 * first + 0.05, "latency grows under load: frames are being queued"
    # The newest frames win: the last output's stamp is recent, not one from the start.
    newest = max(stamp for stamp, _ in latencies.items)
    assert last_sent - newest < bound
    # Memory stays flat (after the first seconds of warm-up of the allocator and caches).
    assert growth(rss[2], rss[-1]) < 0.10, rss
