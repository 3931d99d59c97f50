"""package.xml names every runtime import, so rosdep installs what the nodes need."""
import ast
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# Python modules that are not ROS packages: their rosdep key, or None where the manifest
# explains in a comment why pip provides them (no rosdep key fits).
PYTHON_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
               "matplotlib": "python3-matplotlib", "gi": "python3-gi", "cv2": None, "rosbags": None, "apsw": None,
               "skimage": None, "onnxruntime": None}


def imported_modules(paths) -> set[str]:
    modules = set()
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                modules |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                modules.add(node.module.split(".")[0])
    return modules - set(sys.stdlib_module_names) - {"bifocal_reid_ros"}


def manifest():
    text = (REPO / "package.xml").read_text()
    return {e.text for e in ElementTree.fromstring(text).iter("exec_depend")}, text


def test_every_runtime_import_is_an_exec_depend():
    depends, _ = manifest()
    sources = [*(REPO / "bifocal_reid_ros").rglob("*.py"), *(REPO / "launch").glob("*.py")]
    missing = sorted(m for m in imported_modules(sources)
                     if PYTHON_KEYS.get(m, m) is not None and PYTHON_KEYS.get(m, m) not in depends)
    assert missing == [], f"package.xml lacks exec_depend for {missing}"
    assert {"launch", "launch_ros"} <= imported_modules(REPO.glob("launch/*.py"))


def test_opencv_is_not_the_contrib_less_debian_build():
    depends, text = manifest()
    assert "python3-opencv" not in depends, "Debian's python3-opencv lacks cv2.omnidir and cv2.ximgproc"
    assert "opencv-contrib-python-headless" in text, "the manifest must say where OpenCV contrib comes from"
