"""Rig frames and the static transform tree, against hand arithmetic and the simulator's own
camera placement (sim/world.py, written independently of rig/frames.py)."""
import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bifocal_reid_ros.perception.height import mounting_ground
from bifocal_reid_ros.rig.frames import Link, StaticTransforms, Transform, rectilinear_in_base, rig_links
from bifocal_reid_ros.rig.rig import Mounting, default_rig
from bifocal_reid_ros.sim.world import camera_poses


def pitched_rig(height=4.0, pitch=30.0, yaw_deg=5.0):
    """The reference rig mounted at ``height`` / ``pitch`` with the fisheye turned by ``yaw_deg``
    about its optical y axis."""
    rotation = Rotation.from_euler("y", yaw_deg, degrees=True).as_matrix()
    return dataclasses.replace(default_rig(), mounting=Mounting(height, pitch), rotation=rotation,
                               translation=np.array([0.21, 0.01, -0.02]))


def expected_base_point(optical_point, height, pitch_deg):
    """A rectilinear optical-frame point in the base frame by hand: the camera at (0, 0, height)
    looking forward and down by the pitch; optical x = right = -y, z = forward-down, y = down-back."""
    b = math.radians(pitch_deg)
    x, y, z = optical_point
    right, down, forward = np.array([0, -1, 0]), np.array([-math.sin(b), 0, -math.cos(b)]), \
        np.array([math.cos(b), 0, -math.sin(b)])
    return np.array([0, 0, height]) + x * right + y * down + z * forward


@pytest.mark.parametrize("height,pitch", [(1.2, 0.0), (4.0, 30.0), (4.5, 90.0)])
def test_rectilinear_in_base_is_the_mounting(height, pitch):
    t = rectilinear_in_base(Mounting(height, pitch))
    for p in ([0, 0, 1], [1, 0, 0], [0, 1, 0], [0.3, -0.2, 5.0]):
        assert t.apply(p) == pytest.approx(expected_base_point(p, height, pitch), abs=1e-12)
    # The simulator places the rectilinear camera with X_cam = R (X_world - c); its world is the base frame.
    pose = camera_poses(dataclasses.replace(default_rig(), mounting=Mounting(height, pitch)))["rectilinear"]
    assert t.rotation == pytest.approx(pose.rotation.T, abs=1e-12)
    assert t.translation == pytest.approx(pose.centre, abs=1e-12)
    # Base up seen from the camera is the up vector height_node's mounting ground uses.
    up = mounting_ground(Mounting(height, pitch), np.eye(3)).normal
    assert t.rotation.T @ [0, 0, 1] == pytest.approx(up, abs=1e-12)


def test_fisheye_chain_agrees_with_the_simulator_and_hand_arithmetic():
    rig = pitched_rig()
    tree = StaticTransforms()
    for link in rig_links(rig, "base_link"):
        tree.add(link)
    fish_in_base = tree.lookup("base_link", "fisheye_optical_frame")
    # A point 2 m along the fisheye axis: in the rectilinear frame R (0, 0, 2) + t with R a 5 deg turn about y.
    g = math.radians(5.0)
    in_rect = np.array([2 * math.sin(g) + 0.21, 0.01, 2 * math.cos(g) - 0.02])
    assert fish_in_base.apply([0, 0, 2]) == pytest.approx(expected_base_point(in_rect, 4.0, 30.0), abs=1e-12)
    pose = camera_poses(rig)["fisheye"]
    world = np.array([3.0, -1.0, 0.5])
    assert fish_in_base.inverse().apply(world) == pytest.approx(pose.to_camera(world), abs=1e-12)
    # Looking up the other way, and between siblings, is the inverse.
    assert tree.lookup("fisheye_optical_frame", "base_link").apply(fish_in_base.apply([1, 2, 3])) == \
        pytest.approx([1, 2, 3], abs=1e-12)
    assert tree.lookup("rectilinear_optical_frame", "fisheye_optical_frame").apply([0, 0, 0]) == \
        pytest.approx(rig.translation, abs=1e-12)


def test_tree_links_siblings_replaces_and_refuses_loops_and_unknown_frames():
    tree = StaticTransforms()
    shift = Transform(np.eye(3), [1.0, 0.0, 0.0])
    turn = Transform(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [0.0, 2.0, 0.0])
    tree.add(Link("base", "a", shift))
    tree.add(Link("base", "b", turn))
    # a -> base -> b: p_b = turn^-1 (shift p_a); for p_a = 0: p_base = (1, 0, 0), minus (0, 2, 0) -> (1, -2, 0),
    # turned by -90 deg about z -> (-2, -1, 0).
    assert tree.lookup("b", "a").apply([0, 0, 0]) == pytest.approx([-2.0, -1.0, 0.0], abs=1e-12)
    tree.add(Link("base", "a", Transform(np.eye(3), [5.0, 0.0, 0.0])))  # republished: replaces
    assert tree.lookup("base", "a").apply([0, 0, 0]) == pytest.approx([5, 0, 0])
    with pytest.raises(ValueError, match="loop"):
        tree.add(Link("a", "base", shift))
    with pytest.raises(LookupError, match="'nowhere' is not in the transform tree"):
        tree.lookup("base", "nowhere")
    tree.add(Link("map", "odom", shift))
    with pytest.raises(LookupError, match="not connected"):
        tree.lookup("odom", "a")


def test_rig_links_need_distinct_frame_ids():
    rig = default_rig()
    links = rig_links(rig, "base_link")
    assert [(link.parent, link.child) for link in links] == [("base_link", "rectilinear_optical_frame"),
                                                             ("rectilinear_optical_frame", "fisheye_optical_frame")]
    with pytest.raises(ValueError, match="distinct"):
        rig_links(rig, "rectilinear_optical_frame")


def test_transform_quaternion_round_trip_and_bad_quaternions():
    q = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_quat()
    t = Transform.from_quaternion([1, 2, 3], 2.0 * q)  # normalised on the way in
    assert Transform.from_quaternion(t.translation, t.quaternion).rotation == pytest.approx(t.rotation)
    assert t.rotation == pytest.approx(Rotation.from_quat(q).as_matrix())
    with pytest.raises(ValueError, match="non-zero"):
        Transform.from_quaternion([0, 0, 0], [0, 0, 0, 0])
