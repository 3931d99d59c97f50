"""Start, watch and stop a graph of node executables (what a launch file does, for this venv).

Every node runs in its own process group; its output goes to a log file and, when asked,
to this process's stdout with a ``[name]`` prefix. ``poll`` reports nodes that died, and
``stop`` ends all of them (SIGINT, then SIGKILL after a grace time).

A graph file (YAML) lists the nodes::

    namespace: robot1            # optional, pushed onto every node
    params_files: [rig.yaml]     # optional, given to every node (relative to this file)
    nodes:
      - executable: reid_node
        name: reid_rectilinear   # optional node name (also the log prefix)
        params: {view: rectilinear, gallery: $CONFIG/../gallery.db}
        params_files: []
        remaps: {rectilinear/reid: reid/long}
      - executable: bifocal_bag  # a command with arguments before --ros-args
        name: bag_player
        arguments: [play, $CONFIG/../walk_bag, --loop, --restamp]

``$CONFIG`` in a string parameter or argument is the graph file's folder.
"""
import fcntl
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml


DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / "bifocal_reid_ros_domains"


def acquire_domain_id():
    """Lock and return (domain_id, lock_file) of an unused ROS_DOMAIN_ID in 1..100.

    The flock is held while the lock file is open, so concurrent test runs and benchmarks on
    one machine never share a domain.
    """
    DOMAIN_LOCK_DIR.mkdir(exist_ok=True)
    start = os.getpid() % 100
    for offset in range(100):
        domain = 1 + (start + offset) % 100
        handle = open(DOMAIN_LOCK_DIR / f"{domain}.lock", "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return domain, handle
        except BlockingIOError:
            handle.close()
    raise RuntimeError("no free ROS_DOMAIN_ID in 1..100")


class GraphError(ValueError):
    """A graph file that cannot be used; names the file and the entry."""


@dataclass
class NodeSpec:
    executable: str
    params: dict = field(default_factory=dict)
    params_files: list = field(default_factory=list)
    name: str = ""
    remaps: dict = field(default_factory=dict)
    namespace: str = ""
    arguments: list = field(default_factory=list)  # before --ros-args, as launch's Node(arguments=...)

    @property
    def label(self) -> str:
        return self.name or self.executable

    def argv(self) -> list[str]:
        path = shutil.which(self.executable)
        if path is None:
            raise FileNotFoundError(f"executable '{self.executable}' is not on PATH (source env.sh)")
        argv = [path, *map(str, self.arguments), "--ros-args"]
        if self.name:
            argv += ["-r", f"__node:={self.name}"]
        if self.namespace:
            argv += ["-r", f"__ns:=/{self.namespace.strip('/')}"]
        for source, target in self.remaps.items():
            argv += ["-r", f"{source}:={target}"]
        for params_file in self.params_files:
            argv += ["--params-file", str(params_file)]
        for key, value in self.params.items():
            argv += ["-p", f"{key}:={ros_value(value)}"]
        return argv


def ros_value(value) -> str:
    """A parameter value in ``-p name:=value`` syntax (YAML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(ros_value(v) for v in value) + "]"
    if isinstance(value, str):
        return value if value else "''"
    return repr(value)


def load_graph(path) -> list[NodeSpec]:
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise GraphError(f"{path}: cannot read graph file: {err}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("nodes"), list) or not doc["nodes"]:
        raise GraphError(f"{path}: expected a mapping with a non-empty 'nodes' list")
    unknown = set(doc) - {"namespace", "params_files", "nodes"}
    if unknown:
        raise GraphError(f"{path}: unknown key(s) {sorted(unknown)}")
    config = str(path.resolve().parent)

    def files(entry, where):
        value = entry.get("params_files", [])
        if not isinstance(value, list) or not all(isinstance(f, str) for f in value):
            raise GraphError(f"{path}: {where}.params_files must be a list of paths, got {value!r}")
        resolved = [Path(config) / f for f in value]
        for f in resolved:
            if not f.is_file():
                raise GraphError(f"{path}: {where}.params_files: {f} does not exist")
        return resolved

    shared = files(doc, "graph")
    specs = []
    for i, entry in enumerate(doc["nodes"]):
        where = f"nodes[{i}]"
        if not isinstance(entry, dict) or not isinstance(entry.get("executable"), str):
            raise GraphError(f"{path}: {where} needs an 'executable', got {entry!r}")
        bad = set(entry) - {"executable", "name", "params", "params_files", "remaps", "arguments"}
        if bad:
            raise GraphError(f"{path}: {where}: unknown key(s) {sorted(bad)}")
        params = entry.get("params", {}) or {}
        remaps = entry.get("remaps", {}) or {}
        if not isinstance(params, dict) or not isinstance(remaps, dict):
            raise GraphError(f"{path}: {where}: params and remaps must be mappings")
        arguments = entry.get("arguments", [])
        if not isinstance(arguments, list) or not all(isinstance(a, (str, int, float)) for a in arguments):
            raise GraphError(f"{path}: {where}: arguments must be a list of strings, got {arguments!r}")
        params = {k: v.replace("$CONFIG", config) if isinstance(v, str) else v for k, v in params.items()}
        arguments = [str(a).replace("$CONFIG", config) for a in arguments]
        specs.append(NodeSpec(entry["executable"], params, shared + files(entry, where), entry.get("name", ""),
                              {str(k): str(v) for k, v in remaps.items()}, doc.get("namespace") or "", arguments))
    names = [s.label for s in specs]
    if len(set(names)) != len(names):
        raise GraphError(f"{path}: node names must be unique (give 'name'), got {names}")
    return specs


class GraphRunner:
    def __init__(self, nodes: list[NodeSpec], log_dir: Path, env: dict | None = None, echo: bool = False):
        self.nodes, self.log_dir, self.echo = nodes, Path(log_dir), echo
        self.env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        self.processes: dict[str, subprocess.Popen] = {}
        self._threads = []
        self._print_lock = threading.Lock()

    def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for spec in self.nodes:
            process = subprocess.Popen(spec.argv(), env=self.env, stdout=subprocess.PIPE,
                                       stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                       start_new_session=True)
            self.processes[spec.label] = process
            thread = threading.Thread(target=self._forward, args=(spec.label, process), daemon=True)
            thread.start()
            self._threads.append(thread)

    def _forward(self, name: str, process: subprocess.Popen) -> None:
        with open(self.log_dir / f"{name}.log", "wb") as log:
            for line in process.stdout:
                log.write(line)
                log.flush()
                if self.echo:
                    with self._print_lock:
                        sys.stdout.write(f"[{name}] {line.decode(errors='replace')}")
                        sys.stdout.flush()

    def poll(self) -> dict[str, int]:
        """Nodes that have exited, with their exit codes (negative: killed by that signal)."""
        return {name: p.returncode for name, p in self.processes.items() if p.poll() is not None}

    def log_tail(self, name: str, lines: int = 15) -> str:
        text = (self.log_dir / f"{name}.log").read_text(errors="replace")
        return "\n".join(text.splitlines()[-lines:])

    def stop(self, grace_s: float = 5.0) -> dict[str, int]:
        for process in self.processes.values():
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGINT)
        deadline = time.monotonic() + grace_s
        for process in self.processes.values():
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
        for thread in self._threads:
            thread.join(timeout=2.0)
        return {name: p.returncode for name, p in self.processes.items()}

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()


def exit_reason(code: int) -> str:
    if code < 0:
        return f"killed by {signal.Signals(-code).name}"
    return {0: "ended normally", 1: "start-up error", 2: "stopped on a runtime error"}.get(code, f"exit code {code}")
