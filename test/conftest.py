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
from test_graph_replay import play_image_detector_walks  # noqa: E402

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


PKU_PEOPLE, PKU_VIEWS = 62, [f"{camera}_{orientation}.png" for camera in ("01", "02") for orientation in range(1, 9)]


def pku_problems(path: Path) -> list[str]:
    """List what is wrong with the shared PKU re-id folder ``path``: missing people or images."""
    people = sorted(p for p in path.iterdir() if p.is_dir())
    problems = [] if len(people) == PKU_PEOPLE else [f"{len(people)} people, expected {PKU_PEOPLE}"]
    for person in people:
        missing = [name for name in PKU_VIEWS if not (person / name).is_file()]
        if missing:
            problems.append(f"{person.name}: missing {', '.join(missing)}")
    return problems


def shared_pku() -> Path:
    """Return the shared PKU re-id folder; skip when absent, fail when damaged.

    A damaged folder must not turn the tests that need it into skips.
    """
    path = SHARED_DATA / "reid" / "pku_reid_62"
    if not path.is_dir():
        pytest.skip(f"needs the PKU re-id data set at {path} (absent on a fresh clone)")
    problems = pku_problems(path)
    if problems:
        pytest.fail(f"{path} is damaged: " + "; ".join(problems[:5]))
    return path


@pytest.fixture
def pku_reid() -> Path:
    """Give the shared PKU re-id folder (``shared_pku``)."""
    return shared_pku()


@pytest.fixture
def ros(tmp_path):
    domain_id, lock = acquire_domain_id()
    harness = RosTest(domain_id, tmp_path)
    try:
        yield harness
    finally:
        harness.close()
        lock.close()


@pytest.fixture(scope="session")
def image_detector_walks(tmp_path_factory):
    """The walk played through the image-detector graph as processes and composed, once per
    session (``play_image_detector_walks``), finished."""
    return play_image_detector_walks(tmp_path_factory.mktemp("image_detector_walks"))


def pytest_sessionfinish(session, exitstatus):
    clean_shared_memory(os.environ)
