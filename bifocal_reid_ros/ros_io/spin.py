"""Process entry point shared by every node: init, spin, clean exit codes.

Exit codes: 0 normal end (SIGINT/SIGTERM or end of stream), 1 start-up error (bad
parameter, missing source, bad rig), 2 the node stopped itself on a runtime error.
"""
import signal
import sys

import rclpy
import rclpy.logging
from rclpy.executors import ExternalShutdownException


class StartupError(RuntimeError):
    """The node cannot start; the message says why (it is logged, the process exits 1)."""


def request_exit(node, code: int) -> None:
    """Stop spinning from inside a callback and make the process exit with ``code``."""
    node.exit_code = code
    rclpy.try_shutdown(context=node.context)


def spin_to_shutdown(spin, context) -> None:
    """Call ``spin()`` until shutdown (a signal, the end of a stream, a node's request).

    A signal's shutdown racing the executor as it builds its wait set raises RCLError ("context
    is not valid"): that is the normal end too; any other error is raised.
    """
    try:
        spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        if context.ok():
            raise


def run(node_class, name: str, args=None) -> int:
    """Spin a ``node_class`` node until shutdown; return the process exit code.

    A StartupError or ValueError while the node is built is logged as "cannot start" and gives 1;
    SIGTERM shuts down like SIGINT.
    """
    # SIGTERM ends the process like SIGINT (rclpy only handles SIGINT by default).
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    rclpy.init(args=args)
    node = None
    try:
        node = node_class()
        spin_to_shutdown(lambda: rclpy.spin(node), node.context)
    except KeyboardInterrupt:
        pass  # SIGINT while the node is built
    except (StartupError, ValueError) as err:
        if node is not None:
            raise
        rclpy.logging.get_logger(name).error(f"cannot start: {err}")
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return getattr(node, "exit_code", 0)


def main_for(node_class, name: str):
    """Build a console-script ``main`` for ``node_class``."""
    def main(args=None):
        sys.exit(run(node_class, name, args))
    return main
