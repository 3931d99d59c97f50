"""The code keeps the house style written in setup.cfg: flake8 everywhere, pep257 docstrings outside the tests."""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FLAKE8_PATHS = ["bifocal_reid_ros", "test", "tools", "launch", "compat", "setup.py"]
# Test functions are named for what they check, so test files need no docstrings.
PYDOCSTYLE_PATHS = ["bifocal_reid_ros", "tools", "launch"]
CONFIG = REPO / "setup.cfg"


def run_linter(*command):
    result = subprocess.run([sys.executable, "-m", *command], cwd=REPO, capture_output=True, text=True,
                            timeout=600)
    # Both tools exit 1 with findings on stdout; anything else means the tool itself failed.
    assert result.returncode in (0, 1), f"{command[0]} failed to run:\n{result.stderr}"
    return result.stdout.strip()


def test_flake8_finds_nothing():
    findings = run_linter("flake8", f"--config={CONFIG}", *FLAKE8_PATHS)
    assert findings == "", f"flake8 findings:\n{findings}"


def test_pydocstyle_finds_nothing():
    findings = run_linter("pydocstyle", f"--config={CONFIG}", *PYDOCSTYLE_PATHS)
    assert findings == "", f"pydocstyle findings:\n{findings}"


def test_flake8_applies_the_house_style():
    # A gate that silently lost its configuration (or the quotes plugin) would pass anything.
    probe = "x = 'single'\ny = " + "1" * 120 + "\n"
    result = subprocess.run([sys.executable, "-m", "flake8", f"--config={CONFIG}", "-"], cwd=REPO, input=probe,
                            capture_output=True, text=True, timeout=120)
    codes = {line.split()[1] for line in result.stdout.splitlines()}
    assert {"Q000", "E501"} <= codes, result.stdout + result.stderr
