"""Newest input wins (ros_io/newest.py): a slow worker skips the stale inputs, counts them, reports them."""
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus

import bifocal_reid_ros.ros_io.newest as newest
from bifocal_reid_ros.ros_io.newest import NewestWins


class _Clock:
    def now(self):
        return type("Time", (), {"nanoseconds": time.monotonic_ns()})()


class _Logger:
    def __init__(self):
        self.errors = []

    def error(self, text):
        self.errors.append(text)


class _Node:
    """What NewestWins uses of a node."""

    def __init__(self):
        self.logger, self.clock = _Logger(), _Clock()

    def get_name(self):
        return "fake"

    def get_fully_qualified_name(self):
        return "/fake"

    def get_logger(self):
        return self.logger

    def get_clock(self):
        return self.clock


class _Log:
    def __init__(self):
        self.node, self.sources = _Node(), []

    def add_status_source(self, fn):
        self.sources.append(fn)


def wait_until(condition, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.005)
    return condition()


def test_a_busy_worker_takes_the_newest_input_and_counts_the_replaced():
    release, seen = threading.Event(), []

    def process(item):
        seen.append(item)
        release.wait(10.0)
    log = _Log()
    worker = NewestWins(log, process, "sets")
    try:
        worker.submit(0)
        assert wait_until(lambda: seen == [0])
        for item in range(1, 6):  # arrive while 0 is being processed: only 5 survives
            worker.submit(item)
        release.set()
        assert wait_until(lambda: worker.processed == 2)
        assert seen == [0, 5]
        assert (worker.submitted, worker.dropped) == (6, 4)
        status = log.sources[0]()
        assert status.name == "/fake: sets" and "4 dropped as stale" in status.message
        assert {kv.key: kv.value for kv in status.values}["dropped as stale"] == "4"
    finally:
        worker.close()
    assert not worker._thread.is_alive()


def test_a_worker_that_keeps_up_drops_nothing_and_reports_ok():
    seen = []
    log = _Log()
    worker = NewestWins(log, seen.append)
    try:
        for item in range(20):
            worker.submit(item)
            assert wait_until(lambda: worker.processed == item + 1)
        assert seen == list(range(20)) and worker.dropped == 0
        log.sources[0]()
        time.sleep(0.01)
        assert log.sources[0]().level == DiagnosticStatus.OK
    finally:
        worker.close()


def test_mostly_dropping_is_a_warning():
    release = threading.Event()
    log = _Log()
    worker = NewestWins(log, lambda _: release.wait(10.0))
    try:
        log.sources[0]()  # the window's first sample
        for item in range(10):
            worker.submit(item)
        time.sleep(0.01)
        status = log.sources[0]()
        assert status.level == DiagnosticStatus.WARN, status.message
    finally:
        release.set()
        worker.close()


def test_an_unexpected_error_stops_the_node_with_its_traceback(monkeypatch):
    exits = []
    monkeypatch.setattr(newest, "request_exit", lambda node, code: exits.append(code))
    log = _Log()

    def process(_):
        raise RuntimeError("broken detector")
    worker = NewestWins(log, process)
    worker.submit(1)
    assert wait_until(lambda: exits == [2])
    assert "broken detector" in log.node.logger.errors[0] and "Traceback" in log.node.logger.errors[0]
    worker._thread.join(5.0)
    assert not worker._thread.is_alive()
