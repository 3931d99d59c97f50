"""Re-id data set loaders: PKU, VIPeR, Market-1501 and a generic per-identity folder layout.

Every loader returns a ``ReidDataset`` of image paths (read lazily) with integer person and
camera ids. Layouts:

* ``pku``: ``<id>/<cam>_<orientation>.png`` (e.g. ``001/02_5.png``).
* ``generic``: ``<id>/<cam>_<anything>.<png|jpg|jpeg|bmp>``.
* ``viper``: ``cam_a/<id>_<angle>.bmp`` and ``cam_b/...``; cam_a is camera 1, cam_b camera 2.
* ``market``: ``query/``, ``bounding_box_test/`` (and optional ``bounding_box_train/``) with
  ``<pid>_c<cam>s<seq>_<frame>_<idx>.jpg``. Person id -1 marks junk images (``JUNK_ID``,
  removed from rankings); 0 marks distractors, kept as ordinary non-matching gallery images.
  The fixed split is recorded in ``subsets`` ("train", "query", "gallery").

Files that do not follow a layout's naming are ignored; a layout with no matching file is an
error.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

JUNK_ID = -1
LAYOUTS = ("pku", "viper", "market", "generic")

_PKU = re.compile(r"^(\d+)_(\d+)\.png$")
_GENERIC = re.compile(r"^(\d+)_.*\.(png|jpg|jpeg|bmp)$", re.IGNORECASE)
_VIPER = re.compile(r"^(\d+)_.*\.(bmp|png|jpg|jpeg)$", re.IGNORECASE)
_MARKET = re.compile(r"^(-1|\d+)_c(\d+)s\d+_\d+_\d+\.jpg$")
_VIPER_CAMERAS = {"cam_a": 1, "cam_b": 2}
_MARKET_SUBSETS = {"bounding_box_train": "train", "query": "query", "bounding_box_test": "gallery"}


@dataclass(frozen=True)
class ReidDataset:
    """A re-id data set: image paths with person and camera ids (and the layout's own split, if any)."""

    name: str
    layout: str
    paths: tuple
    person_ids: np.ndarray  # (N,) int64
    camera_ids: np.ndarray  # (N,) int64
    subsets: np.ndarray | None = None  # (N,) str for layouts with a fixed split

    def __len__(self) -> int:
        return len(self.paths)

    def load_images(self, indices=None) -> list:
        """RGB uint8 images (original sizes) for ``indices`` (all when None)."""
        indices = range(len(self)) if indices is None else np.asarray(indices, dtype=np.int64)
        return [_read_rgb(self.paths[i]) for i in indices]


def _read_rgb(path: str) -> np.ndarray:
    image = cv2.imread(path, cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"path: cannot read image {path!r}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _check_dir(path) -> Path:
    path = Path(path)
    if not path.is_dir():
        raise ValueError(f"path: data set directory {str(path)!r} does not exist")
    return path


def _id_folders(root: Path) -> list:
    return sorted(p for p in root.iterdir() if p.is_dir() and p.name.isdigit())


def _folder_files(root: Path, pattern: re.Pattern) -> list:
    """(path, person id, camera id) for ``<id>/<cam>_...`` files matching ``pattern``."""
    return [(str(f), int(folder.name), int(m.group(1)))
            for folder in _id_folders(root)
            for f in sorted(folder.iterdir()) if (m := pattern.match(f.name))]


def detect_layout(path) -> str:
    """Name of the layout of the data set directory ``path``; ValueError if none fits."""
    root = _check_dir(path)
    if all((root / name).is_dir() for name in _VIPER_CAMERAS):
        return "viper"
    if (root / "query").is_dir() and (root / "bounding_box_test").is_dir():
        return "market"
    files = [f for folder in _id_folders(root) for f in folder.iterdir() if f.is_file()]
    if files and all(_PKU.match(f.name) for f in files):
        return "pku"
    if any(_GENERIC.match(f.name) for f in files):
        return "generic"
    raise ValueError(f"path: {str(root)!r} matches no known layout {list(LAYOUTS)}")


def load_dataset(path, layout: str | None = None) -> ReidDataset:
    """Load ``path`` with ``layout`` (one of ``LAYOUTS``; detected when None)."""
    root = _check_dir(path)
    if layout is None:
        layout = detect_layout(root)
    if layout not in LAYOUTS:
        raise ValueError(f"layout: must be one of {list(LAYOUTS)}, got {layout!r}")
    subsets = None
    if layout in ("pku", "generic"):
        entries = _folder_files(root, _PKU if layout == "pku" else _GENERIC)
    elif layout == "viper":
        entries = [(str(f), int(m.group(1)), camera)
                   for folder, camera in _VIPER_CAMERAS.items() if (root / folder).is_dir()
                   for f in sorted((root / folder).iterdir()) if (m := _VIPER.match(f.name))]
    else:
        entries, names = [], []
        for folder, subset in _MARKET_SUBSETS.items():
            if not (root / folder).is_dir():
                continue
            for f in sorted((root / folder).iterdir()):
                if m := _MARKET.match(f.name):
                    entries.append((str(f), int(m.group(1)), int(m.group(2))))
                    names.append(subset)
        subsets = np.array(names, dtype=str)
    if not entries:
        raise ValueError(f"path: no image in {str(root)!r} follows the {layout} layout")
    paths, pids, cams = zip(*entries)
    return ReidDataset(name=root.resolve().name, layout=layout, paths=tuple(paths),
                       person_ids=np.array(pids, dtype=np.int64),
                       camera_ids=np.array(cams, dtype=np.int64), subsets=subsets)
