"""bifocal_container: nodes of a graph file in one process, on one multi-threaded executor.

Reads the same graph file as bifocal_graph (launch arguments as ``name:=value``); every
selected entry (``--nodes``, default all) becomes an instance of its node class with exactly
the ``--ros-args`` its own process would get (name, namespace, remaps, params files, params)
as node-local arguments, so names, topics and parameters are those of the multi-process
graph. ``bifocal_graph --composed`` starts one container for the composable entries and a
process for each other one (a bag player).

Executor: a MultiThreadedExecutor with one thread per node (``--threads``). Each node keeps
its default mutually exclusive callback group, so a node sees its callbacks one at a time as
in its own process, while different nodes run in parallel wherever the GIL is released
(OpenCV remap/SGBM, numpy, the DDS layer's C code); a SingleThreadedExecutor thread per
node measured slower. Topics between the nodes still go through DDS (rclpy has no
intra-process transport): each message is serialised on publish and deserialised by each
subscriber, as between processes.

Exit codes: 0 normal end, 1 a node could not start (logged with its name), 2 a bad graph
file or entry, or a node stopped itself on a runtime error (that ends the whole container:
isolation is what the per-node processes are for).
"""
import argparse
import importlib
import signal
import sys

import bifocal_reid_ros.nodes  # noqa: F401  (its BLAS setting must precede numpy)
from bifocal_reid_ros.cli.graph import launch_argument
from bifocal_reid_ros.cli.parser import split_ros_args
from bifocal_reid_ros.graph import COMPOSABLE, GraphError, NodeSpec, composable_error, read_graph


def select(nodes: list[NodeSpec], labels: list[str], path) -> list[NodeSpec]:
    """Return the graph entries named ``labels``.

    The entries named ``labels`` (all when empty); GraphError for an unknown name or an
    entry that cannot be composed.
    """
    by_label = {s.label: s for s in nodes}
    unknown = [label for label in labels if label not in by_label]
    if unknown:
        raise GraphError(f"{path}: no node(s) named {unknown} (nodes: {sorted(by_label)})")
    chosen = [by_label[label] for label in labels] if labels else nodes
    for spec in chosen:
        reason = composable_error(spec)
        if reason:
            raise GraphError(f"{path}: node {spec.label} cannot run in bifocal_container: {reason}")
    return chosen


def node_class(executable: str):
    """Return the node class of a composable ``executable`` (KeyError for one that is not composable)."""
    module, _, name = COMPOSABLE[executable].partition(":")
    return getattr(importlib.import_module(module), name)


def run(nodes: list[NodeSpec], threads: int | None = None, ros_args: list[str] | None = None) -> int:
    """Run ``nodes`` in one process on a multi-threaded executor until shutdown; return the exit code.

    A node that cannot start is logged and gives 1; otherwise the highest exit code a node asked for.
    """
    import rclpy
    import rclpy.logging
    from rclpy.executors import MultiThreadedExecutor

    from bifocal_reid_ros.ros_io.spin import StartupError, spin_to_shutdown

    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    rclpy.init(args=["bifocal_container", *(ros_args or [])])
    made = []
    executor = None
    try:
        for spec in nodes:
            try:
                # Node-local arguments only: the container's own --ros-args reach no node.
                made.append(node_class(spec.executable)(cli_args=spec.ros_args(), use_global_arguments=False))
            except (StartupError, ValueError) as err:
                rclpy.logging.get_logger(spec.label).error(f"cannot start: {err}")
                return 1
        executor = MultiThreadedExecutor(num_threads=threads or len(made))
        for node in made:
            executor.add_node(node)
        spin_to_shutdown(executor.spin, executor.context)
    except KeyboardInterrupt:
        pass  # SIGINT while the nodes are built
    finally:
        if executor is not None:
            executor.shutdown()
        for node in made:
            node.destroy_node()
        rclpy.try_shutdown()
    return max((getattr(node, "exit_code", 0) for node in made), default=0)


def main(argv=None) -> int:
    """Run the bifocal_container command; return its exit code (2 for a bad graph or node selection)."""
    argv, ros_args = split_ros_args(list(sys.argv[1:] if argv is None else argv))
    parser = argparse.ArgumentParser(prog="bifocal_container", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("graph", help="graph YAML (e.g. config/graph.yaml)")
    parser.add_argument("arguments", nargs="*", type=launch_argument, metavar="name:=value",
                        help="launch arguments of the graph file")
    parser.add_argument("--nodes", nargs="+", default=[], metavar="NAME",
                        help="run only these entries (node name, or executable when unnamed)")
    parser.add_argument("--threads", type=int, metavar="N", help="executor threads (default: one per node)")
    args = parser.parse_args(argv)
    if args.threads is not None and args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    try:
        nodes = select(read_graph(args.graph).resolve(dict(args.arguments)), args.nodes, args.graph)
    except GraphError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return run(nodes, args.threads, ros_args)


if __name__ == "__main__":
    sys.exit(main())
