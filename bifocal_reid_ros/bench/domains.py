"""A ROS_DOMAIN_ID of its own for each test run and benchmark on one machine."""
import fcntl
import os
import tempfile
from pathlib import Path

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
