"""Shared fixtures: real ROS processes on an isolated domain, the shared data folder."""
import os
import tempfile
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from bifocal_reid_ros.reliability.common import clean_shared_memory  # noqa: E402
from bifocal_reid_ros.bench.domains import acquire_domain_id  # noqa: E402
from ros_harness import RosTest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# The observer node in this process must not write to ~/.ros/log either.
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="bifocal_test_ros_log_"))


@pytest.fixture
def shared_data() -> Path:
    """../shared/data, or skip: the real data sets are not part of a fresh clone."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"needs the shared data folder {SHARED_DATA} (absent on a fresh clone)")
    return SHARED_DATA


@pytest.fixture
def ros(tmp_path):
    domain_id, lock = acquire_domain_id()
    harness = RosTest(domain_id, tmp_path)
    try:
        yield harness
    finally:
        harness.close()
        lock.close()


def pytest_sessionfinish(session, exitstatus):
    clean_shared_memory(os.environ)
