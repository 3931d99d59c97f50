"""Per-input rate and age, pairing and frame-rate statuses on ``/diagnostics``.

As diagnostic_updater's FrequencyStatus and TimeStampStatus do, every node reports for each
input topic its rate (over the last ``WINDOW_PERIODS`` diagnostics periods), the age of its
last message and that message's stamp delay. Statuses are published with the node's
rejection status (ros_io/rejections.py, ``RejectionLog.add_status_source``), one per input,
named ``<node>: <topic>``:

* OK only while the input flows (a message within ``diagnostics.input_timeout_s`` and, if
  ``diagnostics.min_rate_hz`` > 0, at least that rate);
* WARN when it has been silent longer than ``diagnostics.input_timeout_s``, is slower than
  ``diagnostics.min_rate_hz``, or nothing has arrived since the node started (a node without
  input is never OK);
* ERROR when an input the node cannot work without (camera_info, the images, the partner of
  a pair) has been silent, or never arrived, for ``diagnostics.error_timeout_s``.

Inputs a node can do without (fusion_node's heights) are reported at OK whatever their
flow; inputs needed only at times (height_node's disparity while people are detected) are
OK while not needed, and their silence counts from when they became needed.

Ages are by the node's clock at arrival (``use_sim_time`` follows ``/clock``, so bag replay
works): header stamps may be far in the past in a replayed bag, so the stamp delay is
reported but never judged. When the clock jumps back (a bag loop) windows restart.

Each stamp pairing (ros_io/sync.py) gets a ``<node>: pairing`` status: WARN when fewer sets
were paired than ``diagnostics.min_pairing_share`` of the slowest paired input's messages
over the window, with the counts of unpaired messages and the newest stamps' offset. A node
that skips pairing while nobody subscribes to its outputs reports "idle: no subscribers" (OK).

Lazy inputs, as image_proc's nodes: outputs made with ``InputMonitor.publisher`` keep the
inputs alive. While none of them has a subscriber (and ``keep_alive()`` is false), the node
holds no subscription on its inputs at all, so no frame is even deserialised; publisher
matched events subscribe it again when a subscriber appears. Its input statuses then read
"idle: no subscribers" (OK). Side outputs (``/diagnostics``, services, events) do not count.

QoS overrides: every publisher and subscription made here accepts rclpy's QoS overriding
parameters (``qos_overrides./<topic>.<publisher|subscription>.<policy>``, read-only, e.g.
``depth``, ``reliability``, ``history``, ``durability``) from a params file.
"""
import copy
import math
from collections import deque

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import QoSPolicyKind
from rclpy.qos_overriding_options import QoSOverridingOptions

from bifocal_reid_ros.ros_io.parameters import Param
from bifocal_reid_ros.ros_io.sync import stamp_seconds, time_sync

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
WINDOW_PERIODS = 5        # rates over the last 5 diagnostics periods (FrequencyStatus' window)
RATE_TOLERANCE = 0.1      # a node's own output below (1 - this) x its target rate warns (FrequencyStatus)
_MIN_TO_JUDGE = 3         # pairing share judged only over at least this many messages per input

DIAGNOSTICS_PARAMS = [
    Param("diagnostics.input_timeout_s", 2.0, "an expected input silent for this long is a WARN on "
          "/diagnostics (nothing received since start: WARN at once) [s]", min=0.01, max=3600.0),
    Param("diagnostics.error_timeout_s", 10.0, "an input the node cannot work without, silent (or never "
          "received) for this long, is an ERROR on /diagnostics [s]", min=0.01, max=86400.0),
    Param("diagnostics.min_rate_hz", 1.0, "an expected input slower than this over the last 5 diagnostics "
          "periods is a WARN [Hz]; 0 = no rate check", min=0.0, max=1000.0),
    Param("diagnostics.min_pairing_share", 0.5, "WARN when fewer sets are paired than this share of the "
          "slowest paired input's messages over the last 5 diagnostics periods", min=0.0, max=1.0),
]


def sync_params(queue_size: int = 4, window_s: float = 0.0) -> list[Param]:
    """Return stereo_image_proc's names for the pairing policy of a node that pairs inputs, and its window."""
    return [
        Param("approximate_sync", False, "pair messages whose stamps differ by up to "
              "approximate_sync_tolerance_seconds (inputs from independent drivers); false = identical "
              "stamps only (one driver stamps every input, as camera_node does)", read_only=True),
        Param("queue_size", queue_size, "pending stamps (exact) or messages per input (approximate) kept "
              "while their partners are awaited; the oldest beyond it is dropped and counted as unpaired",
              min=1, max=1000, read_only=True),
        Param("approximate_sync_tolerance_seconds", 0.02, "largest stamp difference within one approximate "
              "set [s]; the closest partner wins; the set takes the stamp of the node's primary input",
              min=0.0, max=10.0, read_only=True),
        Param("pairing_window_s", window_s, "messages wait for their partners while their stamp is within "
              "this of the newest stamp received (a slow input, e.g. a detector frames behind, still pairs at "
              "any frame rate; queue_size then only caps the memory); 0 = queue_size alone [s]",
              min=0.0, max=60.0, read_only=True),
    ]


class Window:
    """Counters sampled once per diagnostics period; differences over the last WINDOW_PERIODS."""

    def __init__(self):
        self._samples = deque(maxlen=WINDOW_PERIODS + 1)

    def add(self, now: float, counts: tuple) -> bool:
        """Add a sample; False (and the window restarted) when the clock went back."""
        back = bool(self._samples) and now < self._samples[-1][0]
        if back:
            self._samples.clear()
        self._samples.append((now, counts))
        return not back

    def delta(self):
        """(seconds, per-counter differences) over the window, or None before two samples."""
        if len(self._samples) < 2 or self._samples[-1][0] <= self._samples[0][0]:
            return None
        (t0, c0), (t1, c1) = self._samples[0], self._samples[-1]
        return t1 - t0, tuple(b - a for a, b in zip(c0, c1))


class Flow:
    """Arrivals of one input (or a node's own frames), by the node's clock [s]."""

    def __init__(self):
        self.count = 0
        self.last = None       # time of the last arrival
        self.delay = None      # arrival time minus the last message's header stamp
        self.started = None    # first sample: the node's start
        self.since = None      # silence is counted from here at most (start, clock jump, became needed)
        self.window = Window()

    def arrived(self, now: float, stamp_s: float | None = None) -> None:
        """Count one arrival at ``now``; ``stamp_s``, the message's header stamp, gives its delay."""
        self.count += 1
        self.last = now
        self.delay = None if stamp_s is None else now - stamp_s

    def sample(self, now: float) -> None:
        """Add the arrival count at ``now`` to the rate window; a clock going back restarts the silence."""
        if self.started is None:
            self.started = self.since = now
        if not self.window.add(now, (self.count,)):
            self.since = now
            self.last = None if self.last is None else min(self.last, now)

    def rate(self) -> float | None:
        """Return the arrival rate [Hz] over the window, or None before two samples."""
        d = self.window.delta()
        return None if d is None else d[1][0] / d[0]

    def silence(self, now: float) -> float:
        """Return the seconds since the last arrival (or since silence started to count)."""
        return now - max(self.since, -math.inf if self.last is None else self.last)

    def never_received(self) -> bool:
        """Return True while nothing has arrived since the node started.

        Counted, not timed: a lazy node that subscribes late restarts its silence there, and
        still has received nothing.
        """
        return self.count == 0


def flow_level(flow: Flow, now: float, values, needed: int, min_rate_hz: float) -> tuple[int, str]:
    """Level and message of a sampled flow; ``needed`` is the highest level its silence may reach."""
    rate = flow.rate()
    silence, timeout = flow.silence(now), values["diagnostics.input_timeout_s"]
    if flow.never_received():
        text = f"nothing received since start ({silence:.1f} s)"
    elif flow.last is None:
        text = f"nothing received for {silence:.1f} s"
    elif silence > timeout:
        text = f"silent for {silence:.1f} s"
    else:
        text = ("rate not known yet" if rate is None else f"{rate:.2f} Hz") + f", last {silence:.2f} s ago"
    if needed == OK:
        return OK, f"optional: {text}"
    if needed == ERROR and silence > values["diagnostics.error_timeout_s"]:
        return ERROR, f"{text}: the node cannot work without it"
    if flow.never_received() or silence > timeout:
        return WARN, text
    if rate is not None and rate < min_rate_hz:
        return WARN, f"{rate:.2f} Hz, below the expected {min_rate_hz:g} Hz"
    return OK, text


def node_status(node, name: str, level: int, message: str, values: dict) -> DiagnosticStatus:
    """Return the DiagnosticStatus ``<node>: <name>`` of ``node`` with ``values`` as key-value pairs."""
    fqn = node.get_fully_qualified_name()
    return DiagnosticStatus(level=level, name=f"{fqn}: {name}", message=message[:1000], hardware_id=fqn,
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def node_time(node) -> float:
    """Return the node's clock (ROS time: follows /clock with use_sim_time) [s]."""
    return node.get_clock().now().nanoseconds * 1e-9


def _seconds(value) -> str:
    return "n/a" if value is None else f"{value:.3f}"


# rclpy's default policies (history, depth, reliability) plus durability, as for latched outputs.
_OVERRIDABLE = (QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH, QoSPolicyKind.RELIABILITY, QoSPolicyKind.DURABILITY)


def overridable_qos(qos):
    """Return a copy of ``qos`` and the overriding options for an endpoint with QoS overrides.

    A copy, because rclpy writes the overrides into the profile.
    """
    return copy.copy(qos), QoSOverridingOptions(_OVERRIDABLE)


class _Input:
    """One input: what its subscription is made of, and the subscription while subscribed."""

    def __init__(self, args, kwargs, flow):
        self.args, self.kwargs, self.flow = args, kwargs, flow
        self.subscription = None


class InputMonitor:
    """Subscriptions whose flow is reported, stamp pairings whose share is reported, lazy inputs.

    ``log`` is the node's RejectionLog (it publishes the statuses), ``schema`` its
    ParameterSchema (holding DIAGNOSTICS_PARAMS and, for pairing, ``sync_params()``).
    ``keep_alive()``, if given, is true while the node needs its inputs without anyone
    subscribed to its outputs (reid_node collecting a live-track enrolment); call ``update()``
    when its answer may have changed.
    """

    def __init__(self, log, schema, keep_alive=None):
        self.log, self.node, self.schema = log, log.node, schema
        self.keep_alive = keep_alive
        self.outputs = []
        self.inputs: list[_Input] = []
        self.active = True  # a node without outputs made by ``publisher`` always listens

    def publisher(self, msg_type, topic: str, qos, **kwargs):
        """Create an output (QoS overridable) whose subscribers keep the inputs subscribed."""
        qos, overriding = overridable_qos(qos)
        publisher = self.node.create_publisher(
            msg_type, topic, qos, qos_overriding_options=overriding,
            event_callbacks=PublisherEventCallbacks(matched=lambda _info: self.update()), **kwargs)
        self.outputs.append(publisher)
        self.update()
        return publisher

    def wanted(self) -> bool:
        """Whether the inputs are needed now: an output has a subscriber, or ``keep_alive()``."""
        return (not self.outputs or any(p.get_subscription_count() for p in self.outputs)
                or bool(self.keep_alive and self.keep_alive()))

    def update(self) -> None:
        """Subscribe to the inputs, or drop every subscription, as ``wanted()`` says."""
        wanted = self.wanted()
        if wanted == self.active:
            return
        self.active = wanted
        now = node_time(self.node)
        for entry in self.inputs:
            if wanted:
                self._subscribe(entry)
                entry.flow.since = now  # silence while idle does not count
            elif entry.subscription is not None:
                self.node.destroy_subscription(entry.subscription)
                entry.subscription = None
        self.node.get_logger().info("outputs subscribed: inputs subscribed" if wanted else
                                    "no subscribers to the outputs: inputs unsubscribed until one appears")

    def _subscribe(self, entry: _Input) -> None:
        msg_type, topic, callback, qos = entry.args
        qos, overriding = overridable_qos(qos)
        entry.subscription = self.node.create_subscription(msg_type, topic, callback, qos,
                                                           qos_overriding_options=overriding, **entry.kwargs)

    def subscribe(self, msg_type, topic: str, callback, qos, needed: int = ERROR, expected=None, **kwargs) -> None:
        """create_subscription (with QoS overrides) whose input is reported, made only while ``wanted()``.

        ``needed``: ERROR (the node cannot work without it), WARN (it works degraded) or OK
        (optional); ``expected()``, if given, says whether the input is needed at the moment.
        """
        flow = Flow()

        def received(msg):
            stamp = getattr(getattr(msg, "header", None), "stamp", None)
            flow.arrived(node_time(self.node), None if stamp is None else stamp_seconds(stamp))
            callback(msg)
        entry = _Input((msg_type, topic, received, qos), kwargs, flow)
        self.inputs.append(entry)
        if self.active:
            self._subscribe(entry)
        topic_name = self.node.resolve_topic_name(topic)
        state = {"expected": True}

        def status():
            now = node_time(self.node)
            flow.sample(now)
            is_expected = expected is None or bool(expected())
            if is_expected and not state["expected"]:
                flow.since = now  # silence while it was not needed does not count
            state["expected"] = is_expected
            values = self.schema.values
            if not self.active:
                level, message = OK, "idle: no subscribers"
            elif is_expected:
                level, message = flow_level(flow, now, values, needed, values["diagnostics.min_rate_hz"])
            else:
                level, message = OK, "not needed now"
            rate = flow.rate()
            return node_status(self.node, topic_name, level, message, {
                "rate [Hz]": "n/a" if rate is None else f"{rate:.2f}",
                "age [s]": _seconds(None if flow.last is None else now - flow.last),
                "stamp delay [s]": _seconds(flow.delay), "received": flow.count})
        self.log.add_status_source(status)

    def pairing(self, keys, on_reject=None, primary: str | None = None, idle=None, on_drop=None):
        """Return the node's time sync from its parameters, with a pairing status.

        ``idle()``, if given, is true while the node skips pairing for want of subscribers
        (it is idle as well while its inputs are unsubscribed); ``on_drop`` receives the
        incomplete sets dropped (ros_io/sync.py).
        """
        v = self.schema.values
        sync = time_sync(keys, v["approximate_sync"], v["queue_size"], v["approximate_sync_tolerance_seconds"],
                         on_reject, primary, v["pairing_window_s"], on_drop)
        window = Window()

        def status():
            window.add(node_time(self.node), (sync.paired, *(sync.received[k] for k in sync.keys)))
            policy = (f"approximate, tolerance {v['approximate_sync_tolerance_seconds'] * 1e3:g} ms, "
                      f"stamp of {sync.primary}") if sync.approximate else "exact stamps"
            stamps = [sync.newest[k] for k in sync.keys if k in sync.newest]
            offset_ms = (max(stamps)[0] - min(stamps)[0]) * 1e3 + (max(stamps)[1] - min(stamps)[1]) * 1e-6 \
                if len(stamps) == len(sync.keys) else None
            values = {"policy": policy, "queue size": v["queue_size"], "pairing window [s]": v["pairing_window_s"],
                      "sets paired": sync.paired,
                      **{f"received {k}": sync.received[k] for k in sync.keys},
                      **{f"unpaired {k}": sync.unpaired[k] for k in sync.keys},
                      "late": sync.late, "duplicates": sync.duplicates,
                      "newest stamps offset [ms]": "n/a" if offset_ms is None else f"{offset_ms:.3f}"}
            d = window.delta()
            if not self.active or (idle is not None and idle()):
                return node_status(self.node, "pairing", OK, "idle: no subscribers", values)
            slowest = None if d is None else min(d[1][1:])
            if slowest is None or slowest < _MIN_TO_JUDGE:
                return node_status(self.node, "pairing", OK, f"{policy}: too few messages to judge the pairing", values)
            share = d[1][0] / slowest
            unpaired = ", ".join(f"{k} {sync.unpaired[k]}" for k in sync.keys if sync.unpaired[k])
            text = f"{d[1][0]} sets paired of {slowest} messages of the slowest input ({share:.0%}), {policy}"
            if share >= self.schema.values["diagnostics.min_pairing_share"]:
                return node_status(self.node, "pairing", OK, text, values)
            hint = "" if offset_ms is None else f"; newest stamps differ by {offset_ms:.3f} ms"
            return node_status(self.node, "pairing", WARN, f"{text}; unpaired so far: {unpaired or 'none'}{hint}",
                               values)
        self.log.add_status_source(status)
        return sync


class FrameRate:
    """Status of a node's own frame production against its target rate.

    A node's own frame production against its target rate (camera_node): rate, missed
    frames (target x time minus frames made) and failed reads over the window.
    """

    def __init__(self, log, schema, target_hz, name: str = "frames"):
        self.node, self.schema, self.target_hz, self.name = log.node, schema, target_hz, name
        self.frames, self.failures = Flow(), 0
        self._failures = Window()
        log.add_status_source(self.status)

    def produced(self) -> None:
        """Count one frame the node made."""
        self.frames.arrived(node_time(self.node))

    def failed(self) -> None:
        """Count one failed read."""
        self.failures += 1

    def status(self) -> DiagnosticStatus:
        """Return the frame production status: rate, missed frames and failed reads over the window."""
        now, target = node_time(self.node), self.target_hz()
        self.frames.sample(now)
        self._failures.add(now, (self.failures,))
        d, failed = self.frames.window.delta(), self._failures.delta()
        missed = None if d is None else max(0, round(target * d[0] - d[1][0]))
        failed_recently = 0 if failed is None else failed[1][0]
        level, message = flow_level(self.frames, now, self.schema.values, ERROR, (1.0 - RATE_TOLERANCE) * target)
        if failed_recently:
            level, message = max(level, WARN), f"{message}; {failed_recently} failed reads"
        rate = self.frames.rate()
        return node_status(self.node, self.name, level, message, {
            "rate [Hz]": "n/a" if rate is None else f"{rate:.2f}", "target rate [Hz]": f"{target:g}",
            "frames": self.frames.count, "missed frames (window)": "n/a" if missed is None else missed,
            "failed reads": self.failures,
            "age [s]": _seconds(None if self.frames.last is None else now - self.frames.last)})
