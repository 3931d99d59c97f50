"""Data set loaders on tiny fake trees: ids, cameras, Market junk naming, layout detection."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from bifocal_reid_ros.reid.datasets import JUNK_ID, detect_layout, load_dataset

PKU_ROOT = Path(__file__).resolve().parents[2] / "shared" / "data" / "reid" / "pku_reid_62"


def write_image(path: Path, value: int, size=(16, 8)):
    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.zeros((*size, 3), np.uint8)
    image[..., 0] = value  # red channel in RGB, written as BGR by OpenCV
    cv2.imwrite(str(path), image[..., ::-1].copy())


def test_pku_layout(tmp_path):
    for pid in ("001", "007"):
        for cam in ("01", "02"):
            for orientation in (1, 2):
                write_image(tmp_path / pid / f"{cam}_{orientation}.png", int(pid))
    (tmp_path / "README").write_text("not an image folder")
    assert detect_layout(tmp_path) == "pku"
    ds = load_dataset(tmp_path)
    assert len(ds) == 8 and ds.layout == "pku" and ds.subsets is None
    assert sorted(set(ds.person_ids)) == [1, 7]
    assert sorted(set(ds.camera_ids)) == [1, 2]
    assert np.sum((ds.person_ids == 7) & (ds.camera_ids == 2)) == 2
    images = ds.load_images(np.flatnonzero(ds.person_ids == 7)[:1])
    assert images[0].shape == (16, 8, 3) and images[0][0, 0, 0] == 7 and images[0][0, 0, 2] == 0


def test_generic_layout_accepts_free_suffixes(tmp_path):
    write_image(tmp_path / "12" / "3_frame0001.jpg", 1)
    write_image(tmp_path / "12" / "4_x.png", 1)
    write_image(tmp_path / "40" / "3_a.bmp", 1)
    assert detect_layout(tmp_path) == "generic"
    ds = load_dataset(tmp_path)
    assert sorted(zip(ds.person_ids.tolist(), ds.camera_ids.tolist())) == [(12, 3), (12, 4), (40, 3)]


def test_viper_layout_takes_id_from_file_name(tmp_path):
    for pid, angle in ((0, 90), (5, 0), (632, 45)):
        write_image(tmp_path / "cam_a" / f"{pid:03d}_{angle}.bmp", 1)
        write_image(tmp_path / "cam_b" / f"{pid:03d}_{(angle + 90) % 360}.bmp", 2)
    assert detect_layout(tmp_path) == "viper"
    ds = load_dataset(tmp_path)
    assert len(ds) == 6
    by_camera = {c: sorted(ds.person_ids[ds.camera_ids == c].tolist()) for c in (1, 2)}
    assert by_camera == {1: [0, 5, 632], 2: [0, 5, 632]}
    assert all("cam_a" in p for p, c in zip(ds.paths, ds.camera_ids) if c == 1)


def test_market_layout_with_junk_and_distractors(tmp_path):
    names = {
        "query": ["0002_c1s1_000451_00.jpg", "0007_c2s3_070952_01.jpg"],
        "bounding_box_test": ["0002_c2s1_000801_01.jpg", "0002_c1s1_000551_03.jpg",
                              "-1_c1s1_000401_03.jpg", "0000_c3s2_013203_02.jpg",
                              "0007_c1s3_011111_00.jpg", "Thumbs.db"],
        "bounding_box_train": ["0003_c4s1_000101_00.jpg"],
    }
    for folder, files in names.items():
        for name in files:
            if name.endswith(".jpg"):
                write_image(tmp_path / folder / name, 1)
            else:
                (tmp_path / folder / name).write_bytes(b"junk")
    assert detect_layout(tmp_path) == "market"
    ds = load_dataset(tmp_path)
    assert len(ds) == 8
    assert sorted(ds.person_ids[ds.subsets == "query"].tolist()) == [2, 7]
    gallery = ds.subsets == "gallery"
    assert sorted(ds.person_ids[gallery].tolist()) == [JUNK_ID, 0, 2, 2, 7]
    assert ds.camera_ids[gallery & (ds.person_ids == 0)].tolist() == [3]
    assert ds.person_ids[ds.subsets == "train"].tolist() == [3]
    assert ds.camera_ids[ds.subsets == "train"].tolist() == [4]


def test_explicit_layout_and_bad_directories(tmp_path):
    write_image(tmp_path / "ds" / "001" / "01_1.png", 1)
    assert load_dataset(tmp_path / "ds", layout="generic").layout == "generic"
    with pytest.raises(ValueError, match="layout"):
        load_dataset(tmp_path / "ds", layout="cuhk")
    with pytest.raises(ValueError, match="does not exist"):
        load_dataset(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no known layout"):
        detect_layout(tmp_path / "empty")
    with pytest.raises(ValueError, match="viper"):
        load_dataset(tmp_path / "ds", layout="viper")


def test_unreadable_image_is_reported(tmp_path):
    (tmp_path / "001").mkdir()
    (tmp_path / "001" / "01_1.png").write_bytes(b"not a png")
    ds = load_dataset(tmp_path)
    with pytest.raises(ValueError, match="cannot read"):
        ds.load_images([0])


def test_real_pku_tree_when_present():
    if not PKU_ROOT.is_dir():
        pytest.skip(f"PKU re-id data not found at {PKU_ROOT}")
    ds = load_dataset(PKU_ROOT)
    assert ds.layout == "pku"
    assert len(set(ds.person_ids)) == 62 and sorted(set(ds.camera_ids)) == [1, 2]
    assert ds.load_images([0])[0].shape == (128, 48, 3)
