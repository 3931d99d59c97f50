"""`make demo`: the whole graph on its embedded defaults, fed by the rig simulator.

camera_node renders a scenario (default: a person walking 2 m -> 25 m -> 2 m in front of a
robot-height rig) -> dewarp_node -> disparity_node (ROI mode) -> detector_node (ground-truth
boxes) -> reid_node per view -> height_node -> fusion_node. The owner is enrolled from its
live track, then every second one line shows what the graph decides. Exits non-zero if a
node dies.
"""
import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

import rclpy
from ament_index_python.packages import get_package_share_directory
from bifocal_reid_msgs.msg import IdentityArray, PersonHeightArray
from bifocal_reid_msgs.srv import Enroll
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import Image
from stereo_msgs.msg import DisparityImage

from bifocal_reid_ros.graph import GraphRunner, NodeSpec
from bifocal_reid_ros.ros_io.qos import SENSOR_SUBSCRIBER

OWNER_LABEL = 0  # the scenario's first person; its ground-truth track id is its label
WATCHED = {"rectilinear/image_raw": Image, "stereo/disparity": DisparityImage,
           "persons/heights": PersonHeightArray, "persons/identities": IdentityArray}


def graph(scenario: Path, gallery: Path, rate_hz: float) -> list[NodeSpec]:
    views = ("fisheye", "rectilinear")
    return [
        NodeSpec("camera_node", {"sim.scenario": str(scenario), "rate_hz": rate_hz}),
        NodeSpec("dewarp_node"),
        NodeSpec("disparity_node", {"roi_mode": True}),
        NodeSpec("detector_node", {"backend": "groundtruth"}),
        *[NodeSpec("reid_node", {"view": v, "gallery": str(gallery)}, name=f"reid_{v}") for v in views],
        NodeSpec("height_node"),
        NodeSpec("fusion_node", {"owner_id": "owner"}),
    ]


class Observer:
    def __init__(self):
        rclpy.init()
        self.node = rclpy.create_node("demo_observer")
        self.counts = {topic: 0 for topic in WATCHED}
        self.identities = None
        for topic, msg_type in WATCHED.items():
            self.node.create_subscription(msg_type, topic, lambda m, t=topic: self._on(t, m), SENSOR_SUBSCRIBER)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def _on(self, topic, msg):
        self.counts[topic] += 1
        if topic == "persons/identities":
            self.identities = msg

    def enroll_owner(self, num_samples: int, timeout_s: float) -> str:
        client = self.node.create_client(Enroll, "gallery/enroll")
        if not client.wait_for_service(timeout_sec=timeout_s):
            return "gallery/enroll not available"
        request = Enroll.Request(person_id="owner", track_id=OWNER_LABEL, num_samples=num_samples,
                                 timeout_s=timeout_s)
        future = client.call_async(request)
        deadline = time.monotonic() + timeout_s + 10
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.1)
        if not future.done():
            return "enrolment timed out"
        result = future.result()
        return f"{'ok' if result.success else 'failed'}: {result.message} ({result.num_samples} samples)"

    def line(self) -> str:
        rates = " ".join(f"{t.split('/')[-1]}={n}" for t, n in self.counts.items())
        people = "-"
        if self.identities is not None:
            people = ", ".join(
                f"track {i.track_id}: {i.person_id or 'unknown'} ({i.path}, conf {i.confidence:.2f}, "
                f"h {i.height:.2f}+-{i.height_sigma:.2f} m, z {i.position.z:.1f} m)"
                for i in self.identities.identities) or "nobody"
        return f"[{rates}] {people}"

    def close(self):
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown()


def main(argv=None) -> int:
    share = Path(get_package_share_directory("bifocal_reid_ros"))
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", type=Path, default=share / "config" / "scenarios" / "robot_walk.yaml")
    parser.add_argument("--seconds", type=float, default=60.0, help="how long to run after enrolment")
    parser.add_argument("--rate", type=float, default=2.0, help="camera pair rate [Hz]")
    args = parser.parse_args(argv)
    workdir = Path(tempfile.mkdtemp(prefix="bifocal_demo_"))
    runner = GraphRunner(graph(args.scenario, workdir / "gallery.db", args.rate), workdir / "logs")
    print(f"demo: scenario {args.scenario}, logs in {workdir / 'logs'}")
    runner.start()
    observer = Observer()
    code = 0
    try:
        print("demo: enrolling the owner from its live track:", observer.enroll_owner(5, 60.0))
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            time.sleep(1.0)
            dead = runner.poll()
            if dead:
                for name, rc in dead.items():
                    print(f"demo: node {name} exited with code {rc}:\n{runner.log_tail(name)}", file=sys.stderr)
                code = 1
                break
            print(observer.line(), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        observer.close()
        runner.stop()
    return code


if __name__ == "__main__":
    sys.exit(main())
