"""Per-process resource samples from /proc (Linux; no ROS import): RSS, open file
descriptors, CPU time, and the Fast DDS shared-memory files in /dev/shm."""
import os
from pathlib import Path

SHM_DIR = Path("/dev/shm")
# Fast DDS names its segments fastrtps_* / fastdds_* (ports, locks and data segments).
SHM_PREFIXES = ("fastrtps", "fastdds", "sem.fastrtps", "sem.fastdds")


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise ValueError(f"/proc/{pid}/status has no VmRSS")


def open_fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def shm_segments() -> list[str]:
    try:
        return sorted(p.name for p in SHM_DIR.iterdir() if p.name.startswith(SHM_PREFIXES))
    except FileNotFoundError:
        return []


def sample(pid: int) -> dict:
    """{rss_kib, fds, cpu_s} of a live process."""
    return {"rss_kib": rss_kib(pid), "fds": open_fds(pid), "cpu_s": cpu_s(pid)}


def growth(first: float, last: float) -> float:
    """Relative growth last/first - 1 (0 when first is 0)."""
    return (last / first - 1.0) if first else 0.0
