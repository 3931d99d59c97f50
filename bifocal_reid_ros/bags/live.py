"""Live recording and replay of rosbag2 bags over rclpy, as serialized CDR (no deserialisation).

The recorder subscribes with ``raw=True`` to topics as they appear in the graph and stamps
each message with its receive time (the node clock, as ``ros2 bag record`` does). The
player publishes the stored bytes with the original relative timing scaled by a rate and
can publish ``/clock`` with the bag time for nodes running with ``use_sim_time``.
"""
from __future__ import annotations

import contextlib
import importlib
import signal
import threading
import time
from functools import partial

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import InvalidTopicNameException
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.validate_topic_name import validate_topic_name
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosgraph_msgs.msg import Clock

from bifocal_reid_ros.bags.header_stamps import header_stamp_ns, shift_header_stamp, starts_with_header
from bifocal_reid_ros.bags.storage import BagError, BagReader, BagWriter
from bifocal_reid_ros.ros_io.qos import PUBLISHER

RECORD_DEPTH = 10          # receive queue per topic: absorbs write stalls of a few frames
DISCOVERY_PERIOD_S = 0.2
SUBSCRIBER_SETTLE_S = 0.5


def message_class(msgtype: str, topic: str):
    """Return the generated Python class of ``pkg/msg/Name`` (rclpy needs it even for raw CDR)."""
    package, _, name = msgtype.partition("/msg/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        raise BagError(f"topic {topic}: message type {msgtype} is not installed "
                       f"(no Python class {package}.msg.{name})") from None


def _bag_time(duration: Duration) -> QosTime:
    return QosTime(*divmod(duration.nanoseconds, 1_000_000_000))


def qos_to_bag(profile: QoSProfile) -> Qos:
    """Return the rosbags Qos (stored in metadata.yaml and the MCAP channel) of an rclpy profile."""
    return Qos(QosHistory[profile.history.name], profile.depth, QosReliability[profile.reliability.name],
               QosDurability[profile.durability.name], _bag_time(profile.deadline),
               _bag_time(profile.lifespan), QosLiveliness[profile.liveliness.name],
               _bag_time(profile.liveliness_lease_duration), profile.avoid_ros_namespace_conventions)


def qos_for_playback(offered: tuple) -> QoSProfile:
    """Reliability, durability and depth of the first recorded publisher; else the project default."""
    if not offered:
        return PUBLISHER
    first = offered[0]
    reliable = first.reliability != QosReliability.BEST_EFFORT
    latched = first.durability == QosDurability.TRANSIENT_LOCAL
    return QoSProfile(depth=max(first.depth, 1), history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _subscription_qos(offered: list[QoSProfile]) -> QoSProfile:
    # Like ros2 bag: reliable/transient-local only if every publisher offers it, so that
    # no publisher is left unmatched.
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(depth=RECORD_DEPTH, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
                      liveliness=LivelinessPolicy.AUTOMATIC)


class Recorder(Node):
    """Writes the chosen topics (or all) into ``bag``; ``done`` turns true at a duration/count limit."""

    def __init__(self, bag: BagWriter, topics=(), all_topics=False, duration_s=None, max_messages=None,
                 context=None):
        super().__init__("bifocal_bag_recorder", context=context)
        self.bag, self.all_topics = bag, all_topics
        for topic in topics:
            try:
                validate_topic_name(topic)
            except InvalidTopicNameException as err:
                raise BagError(f"cannot record '{topic}': {_first_line(err)}") from None
        self.wanted = {self.resolve_topic_name(t) for t in topics}
        self.duration_ns = None if duration_s is None else int(duration_s * 1e9)
        self.max_messages = max_messages
        self.count, self.first_ns, self.done = 0, None, False
        self.subscriptions_by_topic, self.skipped = {}, set()
        self._started = time.monotonic()
        self._warned_waiting = False
        self.create_timer(DISCOVERY_PERIOD_S, self._discover)

    def _discover(self):
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subscriptions_by_topic or topic in self.skipped:
                continue
            if not (self.all_topics or topic in self.wanted):
                continue
            publishers = [p for p in self.get_publishers_info_by_topic(topic)
                          if (p.node_name, p.node_namespace) != (self.get_name(), self.get_namespace())]
            if not publishers:
                continue  # only subscribers (or only this recorder) so far: nothing to record
            if len(types) > 1:
                self.get_logger().warning(f"{topic} has several types {types}; recording {types[0]}")
            try:
                self._subscribe(topic, types[0], publishers)
            except BagError as err:
                if topic in self.wanted:
                    raise
                self.get_logger().warning(f"not recording {topic}: {err}")
                self.skipped.add(topic)
        missing = sorted(self.wanted - set(self.subscriptions_by_topic))
        if missing and not self._warned_waiting and time.monotonic() - self._started > 3.0:
            self.get_logger().info(f"waiting for publishers on {', '.join(missing)}")
            self._warned_waiting = True
        # Normally the first message at or past the duration ends the recording (_receive); this
        # only ends it when the topics went silent, a grace second later.
        if self.duration_ns is not None and self.first_ns is not None:
            self.done |= self.get_clock().now().nanoseconds - self.first_ns >= self.duration_ns + 1_000_000_000

    def _subscribe(self, topic, msgtype, publishers):
        cls = message_class(msgtype, topic)
        self.bag.add_topic(topic, msgtype, [qos_to_bag(p.qos_profile) for p in publishers])
        qos = _subscription_qos([p.qos_profile for p in publishers])
        self.subscriptions_by_topic[topic] = self.create_subscription(
            cls, topic, partial(self._receive, topic), qos, raw=True)
        self.get_logger().info(f"recording {topic} ({msgtype}, {qos.reliability.name.lower()})")

    def _receive(self, topic, raw: bytes):
        if self.done:
            return
        now = self.get_clock().now().nanoseconds
        if self.first_ns is None:
            self.first_ns = now
        self.bag.write(topic, now, raw)
        self.count += 1
        if self.max_messages is not None and self.count >= self.max_messages:
            self.done = True
        # The bag covers at least the duration: the message that reaches it is kept.
        if self.duration_ns is not None and now - self.first_ns >= self.duration_ns:
            self.done = True


class Player:
    """Publishes the messages of ``bag`` through ``node`` with the recorded timing.

    ``restamp`` (with ``loop``): every pass after the first has its header stamps (and
    ``/clock``) moved past the previous pass by the stamp span of the bag plus its smallest
    stamp step, so consumers that require increasing stamps take every pass as new frames.
    ``stamp_offset_ns`` (with ``restamp``) moves every pass by that much more, so a later play
    continues after an earlier one for nodes still running.
    """

    def __init__(self, node: Node, bag: BagReader, topics=None, remap=None, rate=1.0, loop=False,
                 clock_hz=None, restamp=False, stamp_offset_ns: int = 0):
        if rate <= 0:
            raise BagError(f"rate must be > 0, got {rate}")
        self.node, self.bag, self.rate, self.loop, self.restamp = node, bag, rate, loop, restamp
        self.stamp_offset_ns = stamp_offset_ns if restamp else 0
        available = {t.name: t for t in bag.topics()}
        self.topics = sorted(available) if topics is None else [_absolute(t) for t in topics]
        unknown = [t for t in self.topics if t not in available]
        if unknown:
            raise BagError(f"topic(s) {', '.join(unknown)} not in {bag.path} "
                           f"(it has {', '.join(sorted(available)) or 'no topics'})")
        remap = {_absolute(old): new for old, new in (remap or {}).items()}
        self.publishers = {}
        for t in self.topics:
            try:
                self.publishers[t] = node.create_publisher(
                    message_class(available[t].msgtype, t), remap.get(t, t), qos_for_playback(available[t].qos))
            except InvalidTopicNameException as err:
                raise BagError(f"topic {t}: cannot publish as '{remap.get(t, t)}': {_first_line(err)}") from None
        self.headered = {t for t in self.topics if starts_with_header(message_class(available[t].msgtype, t))}
        self._stamps: set[int] = set()  # header stamps of the first pass, for the restamp offset
        self.clock_period = None if clock_hz is None else 1.0 / clock_hz
        self.clock = node.create_publisher(Clock, "/clock", 10) if clock_hz else None
        self.count = 0
        self._first_wall = self._last_wall = None

    @property
    def elapsed_s(self) -> float:
        """Wall time from the first to the last published message."""
        return 0.0 if self._first_wall is None else self._last_wall - self._first_wall

    def wait_for_subscribers(self, stop: threading.Event) -> bool:
        """Block until every played topic has a subscriber; False if ``stop`` was set first."""
        reported = time.monotonic()
        while not stop.is_set():
            waiting = [t for t, p in self.publishers.items() if p.get_subscription_count() == 0]
            if not waiting:
                # Matching is seen by the publisher first; a subscriber that has not yet
                # matched it back drops the first messages until a retransmission (~200 ms
                # late here), which would distort the timing.
                return not stop.wait(SUBSCRIBER_SETTLE_S)
            if time.monotonic() - reported > 5.0:
                self.node.get_logger().info(f"waiting for subscribers on {', '.join(waiting)}")
                reported = time.monotonic()
            stop.wait(0.05)
        return False

    def play(self, stop: threading.Event) -> int:
        """Publish until the end (or forever with ``loop``) or until ``stop``; returns the count."""
        offset_ns, first = self.stamp_offset_ns, True
        while not stop.is_set():
            played = self._pass(stop, offset_ns, first)
            first = False
            if not self.loop or played == 0:
                break
            if self.restamp:
                offset_ns += self._pass_span_ns()
        for publisher in self.publishers.values():  # reliable data still in flight must arrive
            publisher.wait_for_all_acked(Duration(seconds=2))
        return self.count

    def _pass_span_ns(self) -> int:
        """How far each pass is restamped past the one before: stamp span + smallest step."""
        stamps = sorted(self._stamps)
        steps = [b - a for a, b in zip(stamps, stamps[1:])]
        return stamps[-1] - stamps[0] + min(steps, default=1) if stamps else 0

    def _pass(self, stop, offset_ns: int = 0, first: bool = True) -> int:
        played, start_bag, start_wall, next_clock = 0, None, 0.0, 0.0
        for topic, _, stamp, raw in self.bag.messages(self.topics):
            if start_bag is None:
                start_bag, start_wall = stamp, time.monotonic()
                next_clock = start_wall
            target = start_wall + (stamp - start_bag) / 1e9 / self.rate
            while True:
                now = time.monotonic()
                if self.clock is not None and now >= next_clock:
                    # The tick's scheduled time, not now(): the clock then starts exactly
                    # at the first message and advances in even steps.
                    self._publish_clock(start_bag + offset_ns + round((next_clock - start_wall) * self.rate * 1e9))
                    next_clock += self.clock_period
                if now >= target or stop.is_set():
                    break
                until = target if self.clock is None else min(target, next_clock)
                stop.wait(min(until - now, 0.05))
            if stop.is_set():
                break
            if self.restamp and topic in self.headered:
                if first:
                    self._stamps.add(header_stamp_ns(raw))
                raw = shift_header_stamp(raw, offset_ns)
            self.publishers[topic].publish(raw if type(raw) is bytes else bytes(raw))
            self._last_wall = time.monotonic()
            if self._first_wall is None:
                self._first_wall = self._last_wall
            played += 1
            self.count += 1
        return played

    def _publish_clock(self, stamp_ns: int):
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(stamp_ns, 1_000_000_000)
        self.clock.publish(msg)


def _first_line(err: Exception) -> str:
    return str(err).splitlines()[0].rstrip(":")  # rclpy appends the name with a caret marker


def _absolute(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


@contextlib.contextmanager
def _stop_on_signals():
    """Return an Event set by SIGINT/SIGTERM; the previous handlers come back afterwards."""
    # Own handlers instead of rclpy's: a KeyboardInterrupt raised in the middle of a bag
    # write would leave a half-written record; a flag is checked between callbacks.
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def record(out_dir, topics=(), all_topics=False, storage="mcap", duration_s=None, max_messages=None,
           ros_args=None) -> dict[str, int]:
    """Record until SIGINT/SIGTERM or a limit; the bag is closed (readable) in every case."""
    bag = BagWriter(out_dir, storage)
    context = Context()
    rclpy.init(args=ros_args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = executor = None
    try:
        with _stop_on_signals() as stop:
            node = Recorder(bag, topics, all_topics, duration_s, max_messages, context=context)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            while not (stop.is_set() or node.done):
                executor.spin_once(timeout_sec=0.1)
    finally:
        bag.close()
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    return dict(bag.counts)


def play(bag_path, topics=None, remap=None, rate=1.0, loop=False, clock_hz=None,
         wait_for_subscribers=False, ros_args=None, on_open=None, restamp=False,
         stamp_offset_s: float = 0.0) -> tuple[int, float]:
    """Play a bag until its end (or SIGINT/SIGTERM).

    Returns the number of messages published and the seconds from the first to the last.
    ``on_open(reader)`` is called once the bag is open (the CLI reports damage there).
    """
    with BagReader(bag_path) as bag:
        if on_open is not None:
            on_open(bag)
        context = Context()
        rclpy.init(args=ros_args, context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = None
        try:
            with _stop_on_signals() as stop:
                node = Node("bifocal_bag_player", context=context)
                player = Player(node, bag, topics, remap, rate, loop, clock_hz, restamp, round(stamp_offset_s * 1e9))
                if wait_for_subscribers and not player.wait_for_subscribers(stop):
                    return 0, 0.0
                return player.play(stop), player.elapsed_s
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown(context=context)
