"""camera_node with two simulated GenICam cameras at full resolution.

One ``arv-fake-gv-camera-0.8`` process (GigE Vision over 127.0.0.1) and Aravis's in-process
fake camera (two GigE fakes cannot share 127.0.0.1), both 1936x1216 BayerRG8, free running at
each rate, and software-triggered by camera_node at 10 Hz (the fakes poll their trigger at
25 Hz, so that mode tops out there); camera_node pairs and publishes them. Per run, over
``seconds``:

* pairs received per second at an observer (both images of one stamp),
* pairs lost: the fakes expose on the wall-clock grid of their period, so ``rate x seconds``
  pairs are due,
* camera_node CPU % (utime + stime of its process group over the window),
* pair_slop_s is 0.04 s: the GigE fake's first packet leaves after it has painted the frame
  (~25 ms at this size), the in-process fake's frame arrives at once, and the clock-offset
  estimate keeps each camera's minimum delay, so their mapped stamps differ by about that,
* latency from the pair's stamp (device timestamps mapped to host time; the fakes' device
  clock is the host's wall clock) to arrival at the observer (publish + DDS), p50 / p95.

The ceiling is the highest rate that loses at most 1 % of the pairs.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bifocal_reid_ros.bench.domains import acquire_domain_id
from bifocal_reid_ros.bench.graph import _group_pids, _total
from bifocal_reid_ros.graph import NodeSpec
from bifocal_reid_ros.reliability.procstats import cpu_s
from bifocal_reid_ros.ros_io.sync import stamp_seconds

SIZE = (1936, 1216)
SERIAL = "BENCH1"


def _fake_gv():
    return subprocess.Popen(["arv-fake-gv-camera-0.8", "-i", "127.0.0.1", "-s", SERIAL], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)


def _run_rate(rate_hz: float, seconds: float, work: Path, domain_id: int, observer, trigger: str) -> dict:
    from bifocal_reid_ros.rig.rig import default_rig, save_rig
    rig_file = work / "rig.yaml"
    save_rig(default_rig(), rig_file)
    params = {"rate_hz": float(rate_hz), "fisheye.source": f"aravis:Aravis-Fake-{SERIAL}",
              "rectilinear.source": "aravis:Fake_1", "fisheye.pixel_format": "BayerRG8",
              "rectilinear.pixel_format": "BayerRG8", "fisheye.buffers": 16, "rectilinear.buffers": 16,
              # The fakes expose on the wall clock's grid of their period: free running, they are in step.
              "fisheye.trigger": trigger, "rectilinear.trigger": trigger,
              "fisheye.exposure_us": 1000.0, "rectilinear.exposure_us": 1000.0,
              # The GigE fake paints a full frame (~25 ms) before its first packet leaves, the
              # in-process fake hands it over at once: their mapped stamps differ by that.
              "pair_slop_s": 0.04}
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(work / "ros_log"))
    fake = _fake_gv()
    time.sleep(1.5)
    node = subprocess.Popen(NodeSpec("camera_node", params, [str(rig_file)], "").argv(), env=env,
                            stdout=open(work / f"camera_node_{rate_hz:g}.log", "wb"), stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while not observer.pairs() and time.monotonic() < deadline:
            time.sleep(0.1)
        if not observer.pairs():
            log = (work / f"camera_node_{rate_hz:g}.log").read_text()
            raise RuntimeError(f"no pair from camera_node: {log[-2000:]}")
        time.sleep(2.0)  # warm-up
        pids = _group_pids(node.pid)
        cpu0, start = _total(cpu_s, pids), time.time()
        time.sleep(seconds)
        cpu1, end = _total(cpu_s, pids), time.time()
        pairs = [(a, s) for a, s in observer.pairs() if start <= a < end]
        latency = np.array([a - s for a, s in pairs]) * 1e3
        due = rate_hz * (end - start)
        return {"trigger": trigger, "rate_hz": rate_hz, "pairs_per_s": len(pairs) / (end - start),
                "pairs_lost": max(0, round(due) - len(pairs)), "pairs_due": round(due),
                "cpu_percent": 100.0 * (cpu1 - cpu0) / (end - start),
                "latency_ms_p50": float(np.percentile(latency, 50)) if len(latency) else None,
                "latency_ms_p95": float(np.percentile(latency, 95)) if len(latency) else None}
    finally:
        os.killpg(node.pid, signal.SIGINT)
        try:
            node.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(node.pid, signal.SIGKILL)
            node.wait()
        os.killpg(fake.pid, signal.SIGKILL)
        fake.wait()
        observer.clear()


class _PairObserver:
    """Arrival time and stamp of every pair (both images of one stamp) camera_node publishes."""

    def __init__(self, domain_id: int):
        from sensor_msgs.msg import Image

        from bifocal_reid_ros.ros_io.background import BackgroundNode
        from bifocal_reid_ros.ros_io.qos import SENSOR_SUBSCRIBER
        self._background = BackgroundNode("bench_aravis_observer", domain_id)
        self._lock = threading.Lock()
        self._seen, self._pairs = {}, []
        for cam in ("fisheye", "rectilinear"):
            self._background.node.create_subscription(Image, f"{cam}/image_raw",
                                                      lambda m, c=cam: self._on(c, m), SENSOR_SUBSCRIBER)

    def _on(self, cam, msg):
        now = time.time()
        stamp = stamp_seconds(msg.header.stamp)
        with self._lock:
            other = self._seen.pop(stamp, None)
            if other is not None and other != cam:
                self._pairs.append((now, stamp))
            else:
                self._seen[stamp] = cam
                if len(self._seen) > 100:
                    self._seen.pop(next(iter(self._seen)))

    def pairs(self):
        with self._lock:
            return list(self._pairs)

    def clear(self):
        with self._lock:
            self._seen, self._pairs = {}, []

    def close(self):
        self._background.close()


def bench_aravis(rates=(10.0, 20.0, 30.0), seconds: float = 10.0) -> dict:
    """Measure camera_node on Aravis's simulated GigE camera at each rate; return the pairs lost and the ceiling.

    ``{"skipped": reason}`` when Aravis or its tools are missing.
    """
    from bifocal_reid_ros.capture.aravis import aravis_available
    reason = aravis_available() or (None if shutil.which("arv-fake-gv-camera-0.8") else "aravis-tools missing")
    if reason:
        return {"skipped": reason}
    domain_id, lock = acquire_domain_id()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    observer = _PairObserver(domain_id)
    results = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for rate in rates:
                results.append(_run_rate(rate, seconds, Path(tmp), domain_id, observer, "free_run"))
            software = _run_rate(10.0, seconds, Path(tmp), domain_id, observer, "software")
    finally:
        observer.close()
        lock.close()
    within = [r["rate_hz"] for r in results if r["pairs_lost"] <= 0.01 * r["pairs_due"]]
    return {"size": list(SIZE), "pixel_format": "BayerRG8", "seconds": seconds, "runs": results,
            "software_trigger_10hz": software, "ceiling_hz": max(within) if within else None}


if __name__ == "__main__":
    import json
    print(json.dumps(bench_aravis(), indent=2))
