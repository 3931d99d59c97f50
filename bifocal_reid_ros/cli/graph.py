"""bifocal_graph: run every node of a graph file as its own process (what `ros2 launch` does).

Launch arguments are set as ``name:=value`` after the graph file, as with ``ros2 launch``.
Logs are forwarded with a ``[node]`` prefix and kept in --log-dir. A node that dies is
restarted after its ``respawn_delay_s`` when it respawns (``respawn``, config/graph.yaml's
default); otherwise the whole graph stops (reported with the node's exit reason; exit code 1).
Ctrl-C stops all nodes cleanly. ``--composed`` runs the composable nodes in one
bifocal_container process instead (same names, topics and parameters) and every other entry
(a bag player) as its own process.
"""
import argparse
import signal
import sys
import tempfile
import time
from pathlib import Path

from bifocal_reid_ros.graph import GraphError, GraphRunner, composed, exit_reason, read_graph


def launch_argument(text: str) -> tuple[str, str]:
    """Parse a ``name:=value`` launch argument into (name, value)."""
    name, sep, value = text.partition(":=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected name:=value, got {text!r}")
    return name, value


def main(argv=None) -> int:
    """Run the bifocal_graph command; return its exit code (2 for a bad graph file)."""
    parser = argparse.ArgumentParser(prog="bifocal_graph", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("graph", type=Path, help="graph YAML (e.g. config/graph.yaml)")
    parser.add_argument("arguments", nargs="*", type=launch_argument, metavar="name:=value",
                        help="launch arguments of the graph file")
    parser.add_argument("--log-dir", type=Path, help="where node logs go (default: a new temp dir)")
    parser.add_argument("--quiet", action="store_true", help="do not forward node output")
    parser.add_argument("--composed", action="store_true",
                        help="the composable nodes in one bifocal_container process")
    parser.add_argument("--show-arguments", action="store_true", help="list the launch arguments and exit")
    args = parser.parse_args(argv)
    try:
        graph = read_graph(args.graph)
        if args.show_arguments:
            for arg in graph.arguments.values():
                print(f"{arg.name}:={arg.default_text!r}  ({arg.type.__name__}) {arg.description}")
            return 0
        nodes = graph.resolve(dict(args.arguments))
        if args.composed:
            nodes = composed(nodes, args.graph, dict(args.arguments))
    except GraphError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    log_dir = args.log_dir or Path(tempfile.mkdtemp(prefix="bifocal_graph_"))
    runner = GraphRunner(nodes, log_dir, echo=not args.quiet)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt))
    print(f"bifocal_graph: {len(nodes)} processes ({', '.join(s.label for s in nodes)}), logs in {log_dir}",
          flush=True)
    code = 0
    try:
        runner.start()
        while True:
            dead = runner.supervise()
            if dead:
                for name, rc in dead.items():
                    print(f"bifocal_graph: node {name} {exit_reason(rc)}; stopping the graph", file=sys.stderr)
                code = 1
                break
            time.sleep(0.2)
    except FileNotFoundError as err:
        print(f"error: {err}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        pass
    finally:
        runner.stop()
    return code


if __name__ == "__main__":
    sys.exit(main())
