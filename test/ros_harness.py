"""Test harness: real node processes on an isolated DDS domain, a real rclpy observer.

Each test that uses ``ros`` gets a ROS_DOMAIN_ID of its own, held by an flock so that
concurrent pytest runs on one machine never share a domain; discovery is limited to
localhost, logs go to the test's temp dir, and every started process group is ended.
"""
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

from rcl_interfaces.srv import SetParametersAtomically
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from bifocal_reid_ros.graph import NodeSpec, graph_remaps
from bifocal_reid_ros.ros_io.background import BackgroundNode
from bifocal_reid_ros.ros_io.camera_info import camera_info_from_model
from bifocal_reid_ros.ros_io.image import array_to_image
from bifocal_reid_ros.ros_io.qos import PUBLISHER, SENSOR_SUBSCRIBER

# The default graph's remaps by node name: a node with generic topic names (disparity_node,
# reid_node) started alone gets the graph's topics.
GRAPH_REMAPS = graph_remaps(Path(__file__).resolve().parents[1] / "config" / "graph.yaml")


class NodeProcess:
    """One executable started in its own process group; output goes to a log file."""

    def __init__(self, argv, env, log_path: Path):
        self.argv, self.log_path = argv, log_path
        self._log = open(log_path, "wb")
        self.popen = subprocess.Popen(argv, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True)

    @property
    def returncode(self):
        return self.popen.poll()

    def wait(self, timeout: float) -> int:
        return self.popen.wait(timeout=timeout)

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def signal(self, sig) -> None:
        if self.popen.poll() is None:
            os.killpg(self.popen.pid, sig)

    def stop(self, timeout: float = 5.0) -> int:
        """SIGINT the group, SIGKILL it after ``timeout``; returns the exit code."""
        self.signal(signal.SIGINT)
        try:
            code = self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGKILL)
            code = self.popen.wait(timeout=timeout)
        try:  # children of the group (none expected) must not outlive the test
            os.killpg(self.popen.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self._log.close()
        return code


class Collector:
    """Messages received on one topic, with their arrival times (time.monotonic)."""

    def __init__(self):
        self.messages, self.times = [], []
        self._lock = threading.Lock()

    def __call__(self, msg):
        with self._lock:
            self.messages.append(msg)
            self.times.append(time.monotonic())

    def __len__(self):
        return len(self.messages)


class RosTest:
    """Started processes plus an observer node on the test's own domain."""

    def __init__(self, domain_id: int, tmp_path: Path):
        self.domain_id, self.tmp_path = domain_id, tmp_path
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                        ROS_LOG_DIR=str(tmp_path / "ros_log"), PYTHONUNBUFFERED="1",
                        RCUTILS_LOGGING_BUFFERED_STREAM="0")
        self.processes: list[NodeProcess] = []
        self._parameter_clients = {}
        self._observer = BackgroundNode("test_observer", domain_id)
        self.node = self._observer.node

    def start(self, executable: str, params: dict | None = None, params_file=None,
              name: str | None = None, remaps: dict | None = None, prefix: tuple = ()) -> NodeProcess:
        """Start ``executable`` as a node; ``prefix`` is a command it runs under (such as nsenter)."""
        argv = [*prefix, *NodeSpec(executable, params or {}, [params_file] if params_file else [], name or "",
                                   remaps or {}).argv()]
        log = self.tmp_path / f"{name or executable}-{len(self.processes)}.log"
        process = NodeProcess(argv, self.env, log)
        self.processes.append(process)
        return process

    def collect(self, msg_type, topic: str, qos=SENSOR_SUBSCRIBER, raw: bool = False) -> Collector:
        collector = Collector()
        self.node.create_subscription(msg_type, topic, collector, qos, raw=raw)
        return collector

    def set_parameters(self, node_name: str, values: dict):
        """Set parameters of a running node atomically; the SetParametersResult (successful, reason)."""
        client = self._parameter_clients.get(node_name)
        if client is None:
            client = self._parameter_clients[node_name] = self.node.create_client(
                SetParametersAtomically, f"/{node_name}/set_parameters_atomically")
        assert client.wait_for_service(timeout_sec=15), f"/{node_name} parameter service not available"
        request = SetParametersAtomically.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg() for name, value in values.items()])
        # A reply sent before the node has matched this client's reply reader is lost (the
        # service is "available" once the request side matched); setting values is idempotent.
        for _ in range(3):
            future = client.call_async(request)
            if self.wait_for(future.done, 5):
                return future.result().result
        raise AssertionError(f"/{node_name} did not answer set_parameters (3 tries)")

    def wait_for(self, predicate, timeout: float, poll: float = 0.02, process: NodeProcess | None = None) -> bool:
        """Wait until predicate() is true; fail early if ``process`` died."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            if process is not None and process.returncode is not None:
                return bool(predicate())
            time.sleep(poll)
        return bool(predicate())

    def send_until(self, process: NodeProcess, send, done, timeout: float = 20.0) -> bool:
        """Call ``send()`` every 0.1 s until done() is true; fail early if ``process`` died."""
        for _ in range(int(timeout / 0.1)):
            send()
            if self.wait_for(done, 0.1, process=process):
                return True
        return False

    def close(self):
        for process in self.processes:
            process.stop()
        self._observer.close()


class RectilinearFeed:
    """Publishes a BGR image with its CameraInfo on the raw rectilinear topics, one stamp per second."""

    def __init__(self, ros, rig):
        self.ros = ros
        self.pub = ros.node.create_publisher(Image, "rectilinear/image_raw", PUBLISHER)
        self.info_pub = ros.node.create_publisher(CameraInfo, "rectilinear/camera_info", PUBLISHER)
        self.info = camera_info_from_model(rig.rectilinear)

    def until(self, node, image, done, frames=59) -> bool:
        """Publish ``image`` with stamps 1, 2, ... s until ``done()`` (discovery takes a moment)."""
        for sec in range(1, frames + 1):
            header = Header(frame_id="rectilinear_optical")
            header.stamp.sec = sec
            self.info.header = header
            self.info_pub.publish(self.info)
            self.pub.publish(array_to_image(image, "bgr8", header))
            if self.ros.wait_for(done, 0.5, process=node):
                return True
        return False
