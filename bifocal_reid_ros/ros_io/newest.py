"""Newest input wins: a slow stage works in a thread of its own on the latest input only.

A node whose work per input takes longer than the inputs' period (detector_node's stereo
detection) would otherwise work through a backlog of stale frames in its executor's queue,
falling ever further behind. Here the callbacks only hand the input over (``submit``); one
worker thread processes the newest input handed over, and an input replaced before the worker
took it is dropped and counted. The heavy parts (OpenCV, numpy) release the GIL, so the
callbacks keep up meanwhile. The counts go to ``/diagnostics`` as ``<node>: <name>``: WARN
when more than half of the inputs over the window were dropped.

An exception escaping ``process`` is logged with its traceback and stops the node (exit code
2), as it would from a callback: a worker that died silently would leave a node that never
works again.
"""
import threading
import traceback

from bifocal_reid_ros.ros_io.diagnostics import OK, WARN, Window, node_status, node_time
from bifocal_reid_ros.ros_io.spin import request_exit


class NewestWins:
    """One worker thread processing the newest submitted input; replaced inputs are dropped, counted."""

    def __init__(self, log, process, name: str = "frames"):
        self.node, self.process, self.name = log.node, process, name
        self.submitted = self.processed = self.dropped = 0
        self._pending = None
        self._stopping = False
        self._wake = threading.Condition()
        self._window = Window()
        self._thread = threading.Thread(target=self._run, name=f"{self.node.get_name()} {name}", daemon=True)
        self._thread.start()
        log.add_status_source(self.status)

    def submit(self, item) -> None:
        """Hand ``item`` to the worker; an input still waiting for it is dropped."""
        with self._wake:
            if self._pending is not None:
                self.dropped += 1
            self._pending = item
            self.submitted += 1
            self._wake.notify()

    def _run(self):
        while True:
            with self._wake:
                while self._pending is None and not self._stopping:
                    self._wake.wait()
                if self._stopping:
                    return
                item, self._pending = self._pending, None
            try:
                self.process(item)
            except Exception:  # any error stops the node, as it would from a callback
                if self._stopping:
                    return  # shutting down: the context may be gone under the work
                self.node.get_logger().error(f"{self.name}: {traceback.format_exc()}")
                request_exit(self.node, 2)
                return
            self.processed += 1

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the worker after the input it is working on (waits up to ``timeout_s``)."""
        with self._wake:
            self._stopping = True
            self._wake.notify()
        self._thread.join(timeout_s)

    def status(self):
        """Return the worker's status: inputs processed and dropped as stale, over the window and in all."""
        self._window.add(node_time(self.node), (self.submitted, self.dropped))
        d = self._window.delta()
        recent = "" if d is None else f"; last {d[0]:.0f} s: {d[1][1]} of {d[1][0]} dropped"
        values = {"submitted": self.submitted, "processed": self.processed, "dropped as stale": self.dropped}
        message = f"newest input wins: {self.processed} processed, {self.dropped} dropped as stale{recent}"
        level = WARN if d is not None and d[1][0] and d[1][1] > 0.5 * d[1][0] else OK
        return node_status(self.node, self.name, level, message, values)
