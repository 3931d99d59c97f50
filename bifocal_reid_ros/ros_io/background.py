"""An rclpy node spun in a daemon thread on a context of its own.

For observers that live beside other work: the demo, benchmarks, reliability monitors and
the test harness subscribe through it while their main thread drives processes.
"""
import threading

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor


class BackgroundNode:
    """An rclpy node spun in a daemon thread on a context of its own (optionally on ``domain_id``)."""

    def __init__(self, name: str, domain_id: int | None = None):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        try:
            self.executor.spin()
        except Exception:  # the context is shut down by close()
            pass

    def close(self):
        """Stop spinning, destroy the node and shut its context down."""
        self.executor.shutdown(timeout_sec=1.0)
        self._thread.join(timeout=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
