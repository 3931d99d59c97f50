"""Start, watch and stop a graph of node executables (what a launch file does, for this venv).

Every node runs in its own process group; its output goes to a log file and, when asked,
to this process's stdout with a ``[name]`` prefix. ``poll`` reports nodes that died,
``supervise`` restarts the ones that respawn, and ``stop`` ends all of them (SIGINT, then
SIGKILL after a grace time).

A graph file (YAML) lists the nodes; it is the one description of the graph, read by
``bifocal_graph`` here and by the launch file on a full ROS 2 install::

    launch_arguments:            # optional; set with name:=value on either command line
      gallery: {default: $DATA/gallery.db, description: the gallery file}
      respawn: {default: true, description: restart a node that dies}
    namespace: robot1            # optional, pushed onto every node
    params_files: [rig.yaml]     # optional, given to every node (relative to this file)
    params: {use_sim_time: false}    # optional, given to every node
    respawn: $(var respawn)      # optional default of every node (and respawn_delay_s)
    nodes:
      - executable: reid_node
        name: reid_rectilinear   # optional node name (also the log prefix)
        params: {view: rectilinear, gallery: $(var gallery)}
        params_files: []
        remaps: {image: rectilinear/image_raw, detections: rectilinear/detections, reid: rectilinear/reid}
      - executable: bifocal_bag  # a command with arguments before --ros-args
        name: bag_player
        arguments: [play, $CONFIG/../walk_bag, --loop, --restamp]

``$CONFIG`` in a string is the graph file's folder, ``$DATA`` the user's data folder
(``$XDG_DATA_HOME/bifocal_reid_ros``, default ``~/.local/share/bifocal_reid_ros``).
``$(var name)`` as a whole value is the launch argument ``name``, typed as its default
(a launch argument given as ``0`` for a string default stays the string ``"0"``).
"""
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import yaml


class GraphError(ValueError):
    """A graph file that cannot be used; names the file and the entry."""


ARGUMENT_TYPES = (str, bool, int, float)
_VAR = re.compile(r"\$\(var ([A-Za-z_][A-Za-z0-9_]*)\)")


@dataclass(frozen=True)
class ArgRef:
    """A value that is the launch argument ``name`` (``$(var name)`` in a graph file)."""

    name: str


@dataclass(frozen=True)
class LaunchArgument:
    """One launch argument of a graph file: name, default (whose type is the argument's) and description."""

    name: str
    default: str | bool | int | float
    description: str = ""

    @property
    def type(self) -> type:
        """Return the argument's type: that of its default."""
        return type(self.default)

    @property
    def default_text(self) -> str:
        """The default as launch's DeclareLaunchArgument takes it (a string)."""
        return ros_value(self.default) if isinstance(self.default, bool) else str(self.default)

    def typed(self, text: str):
        """Convert a command-line ``text`` to this argument's type.

        ``text`` given on a command line as this argument's type (launch_ros's
        ``ParameterValue(..., value_type=...)`` rule: no YAML guessing for strings).
        """
        if self.type is str:
            return text
        if self.type is bool:
            if text.lower() not in ("true", "false"):
                raise GraphError(f"launch argument {self.name} must be true or false, got {text!r}")
            return text.lower() == "true"
        try:
            value = yaml.safe_load(text)
            if self.type is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if type(value) is not self.type:
                raise ValueError
            return value
        except (yaml.YAMLError, ValueError):
            raise GraphError(f"launch argument {self.name} must be {self.type.__name__}, got {text!r}") from None


@dataclass
class NodeSpec:
    """One node of a graph: executable, parameters, params files, name, remaps, namespace and arguments."""

    executable: str
    params: dict = field(default_factory=dict)
    params_files: list = field(default_factory=list)
    name: str = ""
    remaps: dict = field(default_factory=dict)
    namespace: str = ""
    arguments: list = field(default_factory=list)  # before --ros-args, as launch's Node(arguments=...)
    respawn: bool = False
    respawn_delay_s: float = 0.0

    @property
    def label(self) -> str:
        """Return the node's name, or its executable when unnamed."""
        return self.name or self.executable

    def argv(self) -> list[str]:
        """Return the command line that starts the node; FileNotFoundError when the executable is not on PATH."""
        path = shutil.which(self.executable)
        if path is None:
            raise FileNotFoundError(f"executable '{self.executable}' is not on PATH (source env.sh)")
        return [path, *map(str, self.arguments), *self.ros_args()]

    def ros_args(self) -> list[str]:
        """``--ros-args ...`` of this node: name, namespace, remaps, params files and params."""
        argv = ["--ros-args"]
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


# Node classes that run inside bifocal_container (their __init__ takes rclpy Node options).
COMPOSABLE = {
    "camera_node": "bifocal_reid_ros.nodes.camera_node:CameraNode",
    "dewarp_node": "bifocal_reid_ros.nodes.dewarp_node:DewarpNode",
    "disparity_node": "bifocal_reid_ros.nodes.disparity_node:DisparityNode",
    "detector_node": "bifocal_reid_ros.nodes.detector_node:DetectorNode",
    "reid_node": "bifocal_reid_ros.nodes.reid_node:ReidNode",
    "height_node": "bifocal_reid_ros.nodes.height_node:HeightNode",
    "fusion_node": "bifocal_reid_ros.nodes.fusion_node:FusionNode",
}
CONTAINER = "bifocal_container"


def composable_error(spec: "NodeSpec") -> str | None:
    """Why ``spec`` cannot run inside bifocal_container, or None when it can."""
    if spec.executable not in COMPOSABLE:
        return (f"executable '{spec.executable}' is no composable node class "
                f"(composable: {', '.join(sorted(COMPOSABLE))})")
    if spec.arguments:
        return f"arguments {spec.arguments} before --ros-args cannot be given to a node class"
    return None


def composed(nodes: list["NodeSpec"], graph_path, arguments: dict[str, str] | None = None) -> list["NodeSpec"]:
    """Return the processes that run ``nodes`` with composition.

    ``nodes`` (resolved from ``graph_path`` with ``arguments``) as one bifocal_container
    process for the composable ones plus a process for each other entry (a bag player). The
    container reads the same graph file; it respawns if any of its nodes does.
    """
    inside = [s for s in nodes if composable_error(s) is None]
    if not inside:
        return list(nodes)
    container = NodeSpec(CONTAINER, arguments=[str(Path(graph_path).resolve()),
                                               *(f"{k}:={v}" for k, v in (arguments or {}).items()),
                                               "--nodes", *(s.label for s in inside)],
                         respawn=any(s.respawn for s in inside),
                         respawn_delay_s=max(s.respawn_delay_s for s in inside))
    return [container] + [s for s in nodes if composable_error(s) is not None]


@dataclass
class GraphFile:
    """Graph file as written, before its launch arguments are resolved.

    A graph file as written: values may still be ``ArgRef``s (the launch file maps them to
    LaunchConfigurations, ``resolve`` to the values given on the command line).
    """

    path: Path
    arguments: dict[str, LaunchArgument]
    namespace: "str | ArgRef"
    nodes: list[NodeSpec]

    def resolve(self, values: dict[str, str] | None = None) -> list[NodeSpec]:
        """Return the nodes with every ``$(var ...)`` replaced by its typed value (given or default)."""
        values = dict(values or {})
        unknown = set(values) - set(self.arguments)
        if unknown:
            raise GraphError(f"{self.path}: unknown launch argument(s) {sorted(unknown)}; "
                             f"known: {sorted(self.arguments)}")
        typed = {name: arg.typed(values[name]) if name in values else arg.default
                 for name, arg in self.arguments.items()}

        def value(v):
            return _expand(typed[v.name], self.path) if isinstance(v, ArgRef) else v

        namespace = value(self.namespace)
        for spec in self.nodes:
            for f in spec.params_files:
                if isinstance(f, ArgRef) and not Path(value(f)).is_file():
                    raise GraphError(f"{self.path}: launch argument {f.name}: {value(f)} does not exist")
        return [replace(spec, params={k: value(v) for k, v in spec.params.items()},
                        remaps={k: value(v) for k, v in spec.remaps.items()},
                        params_files=[Path(value(f)) for f in spec.params_files],
                        respawn=value(spec.respawn), namespace=namespace) for spec in self.nodes]


def ros_value(value) -> str:
    """Return a parameter value in ``-p name:=value`` syntax (YAML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(ros_value(v) for v in value) + "]"
    if isinstance(value, str):
        # rcl YAML-types -p values: a string that reads as another type is quoted.
        try:
            plain = isinstance(yaml.safe_load(value), str) and "'" not in value
        except yaml.YAMLError:
            plain = False
        return value if plain else "'" + value.replace("'", "''") + "'"
    return repr(value)


def user_data_dir() -> Path:
    """Where per-user files (the gallery) live by default: an absolute path, whatever the cwd."""
    base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(base) / "bifocal_reid_ros"


GROUNDTRUTH_ABLATION = "groundtruth"


def simulator_arguments(scenario, detector: str = "stereo") -> dict[str, str]:
    """Return the launch arguments that run config/graph.yaml on the rig simulator.

    camera_node renders ``scenario`` and the detector_node backend ``detector`` finds people in
    the images (default stereo, the rig's detector). ``groundtruth`` is the ablation of
    detection: the simulator's true boxes stand in for a detector (the external backend).
    """
    if detector != GROUNDTRUTH_ABLATION:
        return {"scenario": str(scenario), "detector": detector}
    return {"scenario": str(scenario), "detector": "external",
            **{f"{view}_external_detections": f"{view}/groundtruth/detections" for view in ("fisheye", "rectilinear")}}


def _expand(value, path: Path):
    """Expand ``$CONFIG`` and ``$DATA`` in a string value.

    ``$CONFIG`` and ``$DATA`` in a string value; the user's data folder is made (owner-only)
    when a value uses it, since a fresh account has none and the gallery refuses a missing folder.
    """
    if not isinstance(value, str):
        return value
    if "$DATA" in value:
        user_data_dir().mkdir(mode=0o700, parents=True, exist_ok=True)
    return value.replace("$CONFIG", str(path.resolve().parent)).replace("$DATA", str(user_data_dir()))


def _value(raw, path: Path, where: str, arguments: dict, types=ARGUMENT_TYPES + (list,)):
    """Return a literal (with $CONFIG/$DATA expanded) or an ArgRef for a whole-value ``$(var name)``."""
    if isinstance(raw, str) and _VAR.search(raw):
        match = _VAR.fullmatch(raw)
        if match is None:
            raise GraphError(f"{path}: {where}: $(var ...) must be the whole value, got {raw!r}")
        if match.group(1) not in arguments:
            raise GraphError(f"{path}: {where}: $(var {match.group(1)}) is not a declared launch argument")
        return ArgRef(match.group(1))
    if not isinstance(raw, types):
        raise GraphError(f"{path}: {where} must be one of {[t.__name__ for t in types]}, got {raw!r}")
    return _expand(raw, path)


def _launch_arguments(doc, path: Path) -> dict[str, LaunchArgument]:
    raw = doc.get("launch_arguments", {}) or {}
    if not isinstance(raw, dict):
        raise GraphError(f"{path}: launch_arguments must be a mapping of name: {{default, description}}")
    arguments = {}
    for name, entry in raw.items():
        if not isinstance(entry, dict) or "default" not in entry or set(entry) - {"default", "description"}:
            raise GraphError(f"{path}: launch_arguments.{name} needs 'default' (and optionally 'description'), "
                             f"got {entry!r}")
        if not isinstance(entry["default"], ARGUMENT_TYPES):
            raise GraphError(f"{path}: launch_arguments.{name}.default must be a string, bool or number")
        arguments[str(name)] = LaunchArgument(str(name), _expand(entry["default"], path),
                                              str(entry.get("description", "")))
    return arguments


DEFAULT_RESPAWN_DELAY_S = 1.0  # a node that dies at start-up must not be restarted in a tight loop
NODE_KEYS = {"executable", "name", "params", "params_files", "remaps", "arguments", "respawn", "respawn_delay_s"}
GRAPH_KEYS = {"launch_arguments", "namespace", "params_files", "params", "respawn", "respawn_delay_s", "nodes"}


def read_graph(path) -> GraphFile:
    """Parse and check a graph file without resolving its launch arguments."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise GraphError(f"{path}: cannot read graph file: {err}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("nodes"), list) or not doc["nodes"]:
        raise GraphError(f"{path}: expected a mapping with a non-empty 'nodes' list")
    unknown = set(doc) - GRAPH_KEYS
    if unknown:
        raise GraphError(f"{path}: unknown key(s) {sorted(unknown)}")
    arguments = _launch_arguments(doc, path)
    config = path.resolve().parent

    def files(entry, where):
        value = entry.get("params_files", [])
        if not isinstance(value, list):
            raise GraphError(f"{path}: {where}.params_files must be a list of paths, got {value!r}")
        resolved = []
        for f in value:
            f = _value(f, path, f"{where}.params_files", arguments, (str,))
            if not isinstance(f, ArgRef):
                f = config / f
                if not f.is_file():
                    raise GraphError(f"{path}: {where}.params_files: {f} does not exist")
            resolved.append(f)
        return resolved

    def params(entry, where):
        value = entry.get("params", {}) or {}
        if not isinstance(value, dict):
            raise GraphError(f"{path}: {where}: params must be a mapping")
        return {str(k): _value(v, path, f"{where}.params.{k}", arguments) for k, v in value.items()}

    def respawn(entry, where, default):
        value = entry["respawn"] if "respawn" in entry else default
        if not isinstance(value, ArgRef):
            value = _value(value, path, f"{where}.respawn", arguments, (bool,))
        delay = entry.get("respawn_delay_s")
        if delay is not None and (not isinstance(delay, (int, float)) or isinstance(delay, bool) or delay < 0):
            raise GraphError(f"{path}: {where}.respawn_delay_s must be a number of seconds >= 0, got {delay!r}")
        return value, delay

    shared_files, shared_params = files(doc, "graph"), params(doc, "graph")
    shared_respawn, shared_delay = respawn(doc, "graph", False)
    shared_delay = DEFAULT_RESPAWN_DELAY_S if shared_delay is None else shared_delay
    namespace = _value(doc.get("namespace") or "", path, "namespace", arguments, (str,))
    specs = []
    for i, entry in enumerate(doc["nodes"]):
        where = f"nodes[{i}]"
        if not isinstance(entry, dict) or not isinstance(entry.get("executable"), str):
            raise GraphError(f"{path}: {where} needs an 'executable', got {entry!r}")
        bad = set(entry) - NODE_KEYS
        if bad:
            raise GraphError(f"{path}: {where}: unknown key(s) {sorted(bad)}")
        remaps = entry.get("remaps", {}) or {}
        if not isinstance(remaps, dict):
            raise GraphError(f"{path}: {where}: remaps must be a mapping")
        remaps = {str(k): _value(str(v), path, f"{where}.remaps.{k}", arguments, (str,)) for k, v in remaps.items()}
        arguments_ = entry.get("arguments", [])
        if not isinstance(arguments_, list) or not all(isinstance(a, (str, int, float)) for a in arguments_):
            raise GraphError(f"{path}: {where}: arguments must be a list of strings, got {arguments_!r}")
        node_respawn, node_delay = respawn(entry, where, shared_respawn)
        specs.append(NodeSpec(entry["executable"], {**shared_params, **params(entry, where)},
                              shared_files + files(entry, where), entry.get("name", ""),
                              remaps, "",
                              [str(_expand(str(a), path)) for a in arguments_], node_respawn,
                              float(shared_delay if node_delay is None else node_delay)))
    names = [s.label for s in specs]
    if len(set(names)) != len(names):
        raise GraphError(f"{path}: node names must be unique (give 'name'), got {names}")
    return GraphFile(path, arguments, namespace, specs)


def graph_remaps(path) -> dict[str, dict[str, str]]:
    """Each node's remaps in the graph file ``path`` (launch arguments at their defaults), by node label.

    For tools and tests that start a node of the graph on its own, with the graph's topics.
    """
    graph = read_graph(path)

    def value(v):
        return graph.arguments[v.name].default if isinstance(v, ArgRef) else v
    return {spec.label: {k: value(v) for k, v in spec.remaps.items()} for spec in graph.nodes}


def load_graph(path, arguments: dict[str, str] | None = None) -> list[NodeSpec]:
    """Return the nodes of a graph file.

    The nodes of a graph file, launch arguments set from ``arguments`` (strings, as typed
    on a command line) or their defaults.
    """
    return read_graph(path).resolve(arguments)


class GraphRunner:
    """Processes of a graph's nodes, each in its own process group with its output in ``log_dir``."""

    def __init__(self, nodes: list[NodeSpec], log_dir: Path, env: dict | None = None, echo: bool = False):
        self.nodes, self.log_dir, self.echo = nodes, Path(log_dir), echo
        self.env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        self.processes: dict[str, subprocess.Popen] = {}
        self._threads = []
        self._print_lock = threading.Lock()
        self._died_at: dict[str, float] = {}
        self.respawns: Counter = Counter()

    def start(self) -> None:
        """Start every node."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for spec in self.nodes:
            self._spawn(spec)

    def _spawn(self, spec: NodeSpec) -> None:
        process = subprocess.Popen(spec.argv(), env=self.env, stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                   start_new_session=True)
        self.processes[spec.label] = process
        thread = threading.Thread(target=self._forward, args=(spec.label, process), daemon=True)
        thread.start()
        self._threads.append(thread)

    def _forward(self, name: str, process: subprocess.Popen) -> None:
        # Appending: a respawned node's log follows its predecessor's.
        with open(self.log_dir / f"{name}.log", "ab") as log:
            for line in process.stdout:
                log.write(line)
                log.flush()
                if self.echo:
                    self._echo(name, line.decode(errors="replace"))

    def _echo(self, name: str, text: str) -> None:
        with self._print_lock:
            sys.stdout.write(f"[{name}] {text}")
            sys.stdout.flush()

    def supervise(self) -> dict[str, int]:
        """Restart the dead nodes that respawn; return the others.

        Restart each dead node that respawns once its ``respawn_delay_s`` has passed (counted
        in ``respawns``); return the dead nodes that do not respawn, with their exit codes.
        """
        now = time.monotonic()
        final = {}
        for spec in self.nodes:
            code = self.processes[spec.label].poll()
            if code is None:
                continue
            if not spec.respawn:
                final[spec.label] = code
                continue
            died = self._died_at.setdefault(spec.label, now)
            if now - died >= spec.respawn_delay_s:
                del self._died_at[spec.label]
                self.respawns[spec.label] += 1
                if self.echo:
                    self._echo(spec.label, f"{exit_reason(code)}; respawn {self.respawns[spec.label]}\n")
                self._spawn(spec)
        return final

    def poll(self) -> dict[str, int]:
        """Nodes that have exited, with their exit codes (negative: killed by that signal)."""
        return {name: p.returncode for name, p in self.processes.items() if p.poll() is not None}

    def log_tail(self, name: str, lines: int = 15) -> str:
        """Return the last ``lines`` lines of node ``name``'s log."""
        text = (self.log_dir / f"{name}.log").read_text(errors="replace")
        return "\n".join(text.splitlines()[-lines:])

    def stop(self, grace_s: float = 5.0) -> dict[str, int]:
        """Stop every node with SIGINT, SIGKILL after ``grace_s``; return their exit codes by name."""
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
    """Return what a node's exit ``code`` means, in words."""
    if code < 0:
        return f"killed by {signal.Signals(-code).name}"
    return {0: "ended normally", 1: "start-up error", 2: "stopped on a runtime error"}.get(code, f"exit code {code}")
