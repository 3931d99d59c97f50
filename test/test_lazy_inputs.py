"""Lazy inputs and QoS overrides, on disparity_node in the default graph's topics.

A node whose outputs nobody subscribes to holds no subscription on its inputs (so it receives
no frame at all) and says so on /diagnostics; it subscribes again when a subscriber appears.
QoS overrides given as parameters reach the endpoints, as the ROS graph reports them.
"""
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from stereo_msgs.msg import DisparityImage

import test_disparity_node as disparity_t
from ros_harness import Collector
from bifocal_reid_ros.ros_io.qos import SENSOR_SUBSCRIBER

LEFT_IMAGE, RIGHT_IMAGE = "/stereo/rectilinear/image_rect", "/stereo/fisheye/image_rect"


def input_statuses(diagnostics, topic):
    """disparity_node's statuses of ``topic``, oldest first."""
    return [s for msg in list(diagnostics.messages) for s in msg.status
            if s.hardware_id == "/disparity_node" and s.name.endswith(topic)]


def received(status) -> int:
    return int(next(v.value for v in status.values if v.key == "received"))


def test_no_subscriber_no_input_subscription_and_it_resumes_when_one_subscribes(ros):
    diagnostics = ros.collect(DiagnosticArray, "/diagnostics")
    node = ros.start("disparity_node", params=disparity_t.SMALL, remaps=disparity_t.REMAPS)
    publisher = disparity_t.PairPublisher(ros)
    images = disparity_t.pair()
    image_pub = publisher.pubs["rectilinear"][0]

    # Idle: frames are published, but the node has no subscription to receive them.
    assert ros.wait_for(lambda: len(input_statuses(diagnostics, LEFT_IMAGE)) >= 3, 30, process=node), node.output()
    for _ in range(20):
        publisher.publish(images)
        ros.wait_for(lambda: False, 0.05)
    assert image_pub.get_subscription_count() == 0
    idle = input_statuses(diagnostics, LEFT_IMAGE)[-1]
    assert idle.level == DiagnosticStatus.OK and idle.message == "idle: no subscribers", idle
    assert received(idle) == 0
    assert "inputs unsubscribed" in node.output()

    # A subscriber to an output: the node subscribes to its inputs and produces again.
    disparities = Collector()
    subscription = ros.node.create_subscription(DisparityImage, "stereo/disparity", disparities, SENSOR_SUBSCRIBER)
    assert disparity_t.publish_until(ros, node, publisher, images, lambda: len(disparities)), node.output()
    assert image_pub.get_subscription_count() == 1
    assert ros.wait_for(lambda: received(input_statuses(diagnostics, LEFT_IMAGE)[-1]) > 0, 10, process=node)

    # The subscriber leaves: the input subscriptions go again, and the node is idle, not silent.
    ros.node.destroy_subscription(subscription)
    assert ros.wait_for(lambda: image_pub.get_subscription_count() == 0, 20, process=node), node.output()
    assert ros.wait_for(lambda: input_statuses(diagnostics, LEFT_IMAGE)[-1].message == "idle: no subscribers",
                        10, process=node)
    assert all(s.level == DiagnosticStatus.OK for s in input_statuses(diagnostics, LEFT_IMAGE)
               if s.message == "idle: no subscribers")


def test_qos_overrides_reach_the_publisher_and_the_subscription(ros, tmp_path):
    overrides = {"/stereo/disparity": {"publisher": {"reliability": "best_effort", "durability": "transient_local"}},
                 LEFT_IMAGE: {"subscription": {"reliability": "reliable"}}}
    params = tmp_path / "qos.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"qos_overrides": overrides}}}))
    node = ros.start("disparity_node", params=disparity_t.SMALL, params_file=params, remaps=disparity_t.REMAPS)
    disparities = ros.collect(DisparityImage, "stereo/disparity")  # subscribed: the inputs are too

    def endpoints(query, topic):
        return [e for e in query(topic) if e.node_name == "disparity_node"]
    assert ros.wait_for(lambda: endpoints(ros.node.get_publishers_info_by_topic, "/stereo/disparity")
                        and endpoints(ros.node.get_subscriptions_info_by_topic, LEFT_IMAGE)
                        and endpoints(ros.node.get_subscriptions_info_by_topic, RIGHT_IMAGE), 30, process=node), \
        node.output()
    publisher = endpoints(ros.node.get_publishers_info_by_topic, "/stereo/disparity")[0].qos_profile
    assert publisher.reliability == ReliabilityPolicy.BEST_EFFORT
    assert publisher.durability == DurabilityPolicy.TRANSIENT_LOCAL
    subscription = endpoints(ros.node.get_subscriptions_info_by_topic, LEFT_IMAGE)[0].qos_profile
    assert subscription.reliability == ReliabilityPolicy.RELIABLE
    # Not overridden: the node's own profile (the right image is best effort, as sensor data).
    right = endpoints(ros.node.get_subscriptions_info_by_topic, RIGHT_IMAGE)[0].qos_profile
    assert right.reliability == ReliabilityPolicy.BEST_EFFORT
    # The overridden endpoint still works: a best-effort subscriber gets the disparities.
    publisher = disparity_t.PairPublisher(ros)
    assert disparity_t.publish_until(ros, node, publisher, disparity_t.pair(), lambda: len(disparities)), \
        node.output()
