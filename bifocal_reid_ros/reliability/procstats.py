"""Per-process resource samples from /proc.

Per-process resource samples from /proc (Linux; no ROS import): RSS, open file
descriptors, CPU time, and the Fast DDS shared-memory files in /dev/shm.
"""
import os
import re
from pathlib import Path

SHM_DIR = Path("/dev/shm")
# Fast DDS names its segments fastrtps_* / fastdds_* (ports, locks and data segments).
SHM_PREFIXES = ("fastrtps", "fastdds", "sem.fastrtps", "sem.fastdds")


def rss_kib(pid: int) -> int:
    """Return the resident set size of process ``pid`` [KiB]; ValueError when /proc has none for it."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise ValueError(f"/proc/{pid}/status has no VmRSS")


def open_fds(pid: int) -> int:
    """Return the number of open file descriptors of process ``pid``."""
    return len(os.listdir(f"/proc/{pid}/fd"))


def cpu_s(pid: int) -> float:
    """Return the CPU time (user + system) of process ``pid`` [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def shm_segments() -> list[str]:
    """Return the sorted names of the Fast DDS files in /dev/shm (none when /dev/shm is missing)."""
    try:
        return sorted(p.name for p in SHM_DIR.iterdir() if p.name.startswith(SHM_PREFIXES))
    except FileNotFoundError:
        return []


_PORT_BASE, _DOMAIN_GAIN = 7400, 250  # RTPS port mapping: port = 7400 + 250 * domain + offset
_PORT_SEGMENT = re.compile(r"^(?:sem\.)?fast(?:rtps|dds)_port(\d+)(?:_.*)?$")


def shm_domain(name: str) -> int | None:
    """Return the ROS domain of a Fast DDS port segment, or None.

    ROS domain of a Fast DDS port segment (its name carries the RTPS port), None for other
    entries and for ports outside the domain mapping (such as Fast DDS's own port 7000).
    """
    match = _PORT_SEGMENT.match(name)
    if match is None or int(match.group(1)) < _PORT_BASE:
        return None
    return (int(match.group(1)) - _PORT_BASE) // _DOMAIN_GAIN


def shm_in_use() -> set[str]:
    """Return the names of /dev/shm entries some live process uses.

    Names of /dev/shm entries some live process has open or mapped (Fast DDS maps its
    segments and keeps its port lock files open).
    """
    used = set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            paths = [line.split(None, 5)[-1] for line in (proc / "maps").read_text().splitlines()]
            fds = list((proc / "fd").iterdir())
        except OSError:  # gone meanwhile, or not ours to read
            continue
        for fd in fds:
            try:
                paths.append(os.readlink(fd))
            except OSError:  # closed meanwhile (e.g. the descriptor that listed the directory)
                pass
        used.update(p[len("/dev/shm/"):].removesuffix(" (deleted)") for p in paths if p.startswith("/dev/shm/"))
    return used


def sample(pid: int) -> dict:
    """{rss_kib, fds, cpu_s} of a live process."""
    return {"rss_kib": rss_kib(pid), "fds": open_fds(pid), "cpu_s": cpu_s(pid)}


def growth(first: float, last: float) -> float:
    """Relative growth last/first - 1 (0 when first is 0)."""
    return (last / first - 1.0) if first else 0.0
