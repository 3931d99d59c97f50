"""Start, watch and stop a graph of node executables (what a launch file does, for this venv).

Every node runs in its own process group with its output in a log file; ``poll`` reports
a node that died, and ``stop`` ends all of them (SIGINT, then SIGKILL after a grace time).
"""
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class NodeSpec:
    executable: str
    params: dict = field(default_factory=dict)
    params_files: list = field(default_factory=list)
    name: str = ""

    def argv(self) -> list[str]:
        path = shutil.which(self.executable)
        if path is None:
            raise FileNotFoundError(f"executable '{self.executable}' is not on PATH (source env.sh)")
        argv = [path, "--ros-args"]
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


class GraphRunner:
    def __init__(self, nodes: list[NodeSpec], log_dir: Path, env: dict | None = None):
        self.nodes, self.log_dir = nodes, Path(log_dir)
        self.env = dict(os.environ if env is None else env)
        self.processes: dict[str, subprocess.Popen] = {}
        self._logs = {}

    def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for spec in self.nodes:
            name = spec.name or spec.executable
            log = open(self.log_dir / f"{name}.log", "wb")
            self._logs[name] = log
            self.processes[name] = subprocess.Popen(spec.argv(), env=self.env, stdout=log,
                                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                                    start_new_session=True)

    def poll(self) -> dict[str, int]:
        """Nodes that have exited, with their exit codes."""
        return {name: p.returncode for name, p in self.processes.items() if p.poll() is not None}

    def log_tail(self, name: str, lines: int = 15) -> str:
        self._logs[name].flush()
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
        for log in self._logs.values():
            log.close()
        return {name: p.returncode for name, p in self.processes.items()}

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()
