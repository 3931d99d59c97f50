"""Ground positions with their uncertainty, and the orientation rule (perception/positions.py).

The near-path foot point is checked on the simulator: people rendered at known ground positions
(the truth, used for evaluation only); each person's box is what a detector on the dewarped view
finds, the bounds of their rendered fisheye pixels seen in that view; the position from the box
must lie within its stated sigma of the truth."""
import dataclasses
import math

import numpy as np
import pytest

from bifocal_reid_ros.perception.height import mounting_ground
from bifocal_reid_ros.perception.positions import Headings, Position, PositionError, ground_foot_point, \
    ground_plane_in, transformed
from bifocal_reid_ros.rectify.dewarp import dewarped_camera
from bifocal_reid_ros.rig.frames import StaticTransforms, Transform, rectilinear_in_base, rig_links
from bifocal_reid_ros.rig.precision import point_covariance, point_sigmas
from bifocal_reid_ros.rig.rig import Mounting, default_rig
from bifocal_reid_ros.sim.render import RigRenderer, scaled_rig
from bifocal_reid_ros.sim.textures import procedural_appearance
from bifocal_reid_ros.sim.world import PERSON_RADIUS_M, Person, WorldState

SIGMA_PX = 2.0  # fusion_node's foot_sigma_px default
RADIUS_SIGMA_M = 0.05  # fusion_node's person_radius_sigma_m default


def base_transforms(rig):
    tree = StaticTransforms()
    for link in rig_links(rig, "base_link"):
        tree.add(link)
    rect = tree.lookup("base_link", rig.rectilinear.frame_id)
    ground = ground_plane_in(rect, mounting_ground(rig.mounting, np.eye(3)).normal, rig.mounting.height_m)
    return tree.lookup("base_link", rig.fisheye.frame_id), ground


def dewarped_box(mask, fisheye, view):
    """Integer (x, y, w, h) bounding the pixels of ``mask`` (raw fisheye) in the dewarped ``view``."""
    v, u = np.nonzero(mask)
    pixels = np.round(view.project(fisheye.unproject(np.stack([u, v], axis=-1).astype(float))))
    assert np.all((pixels >= 0) & (pixels < [view.width, view.height])), "the person leaves the dewarped view"
    (x0, y0), (x1, y1) = pixels.min(axis=0), pixels.max(axis=0)
    return int(x0), int(y0), int(x1 - x0 + 1), int(y1 - y0 + 1)


@pytest.mark.parametrize("height,pitch,spots", [
    (1.2, 0.0, [(1.2, 0.3), (2.0, -0.8), (3.0, -2.2), (1.5, 1.2)]),      # robot
    (4.0, 30.0, [(3.0, 0.0), (4.5, -1.5), (6.0, 1.0)]),                 # security mounting
])
def test_near_path_foot_point_is_within_its_sigma_of_the_truth_on_the_simulator(height, pitch, spots):
    rig = scaled_rig(dataclasses.replace(default_rig(), mounting=Mounting(height, pitch)), 0.5)
    view = dewarped_camera(rig.fisheye, 640, 480, hfov_deg=120.0)
    fish_in_base, (normal, offset) = base_transforms(rig)
    rng = np.random.default_rng(0)
    people = tuple(Person(f"p{i}", x, y, 0.0, 1.75, procedural_appearance(rng)) for i, (x, y) in enumerate(spots))
    frame = RigRenderer(rig).render(WorldState(people), 500.0, rng)
    visible = sorted(p.label for p in frame.people["fisheye"] if p.fully_visible)
    assert visible == list(range(len(people))), "every person must be whole in the fisheye view"
    worst = 0.0
    for label in visible:
        box = dewarped_box(frame.labels["fisheye"] == label, rig.fisheye, view)
        got = ground_foot_point(box, view, fish_in_base, normal, offset, SIGMA_PX, PERSON_RADIUS_M, RADIUS_SIGMA_M)
        error = got.point[:2] - people[label].foot[:2]
        mahalanobis = math.sqrt(error @ np.linalg.solve(got.covariance[:2, :2], error))
        worst = max(worst, mahalanobis)
        print(f"{height} m / {pitch} deg, truth {people[label].foot[:2]}: error {100 * error} cm, "
              f"sigma {100 * np.sqrt(np.diag(got.covariance)[:2])} cm, {mahalanobis:.2f} sigma")
        assert abs(got.point[2]) < 1e-9, "the foot point lies on the ground (base z = 0 here)"
        assert mahalanobis < 3.0, (label, error, np.sqrt(np.diag(got.covariance)))
    assert worst > 0.0


def test_foot_point_covariance_matches_monte_carlo_pixel_noise():
    # Level: the body's axis is an image column, so shifting the box shifts the foot pixel alike.
    rig = dataclasses.replace(default_rig(), mounting=Mounting(1.2, 0.0))
    view = dewarped_camera(rig.fisheye, 1280, 960, hfov_deg=120.0)
    fish_in_base, (normal, offset) = base_transforms(rig)
    box = (700, 300, 80, 400)
    stated = ground_foot_point(box, view, fish_in_base, normal, offset, SIGMA_PX, 0.15)
    rng = np.random.default_rng(1)
    noise = rng.normal(0.0, SIGMA_PX, (3000, 2))
    # Moving the box's x and y moves its bottom centre by the same pixels.
    points = np.array([ground_foot_point((box[0] + du, box[1] + dv, box[2], box[3]), view, fish_in_base, normal,
                                         offset, SIGMA_PX, 0.15).point for du, dv in noise])
    empirical = np.cov(points[:, :2].T)
    assert np.linalg.eigvalsh(empirical) == pytest.approx(np.linalg.eigvalsh(stated.covariance[:2, :2]), rel=0.1)
    assert points.mean(axis=0) == pytest.approx(stated.point, abs=0.01)


def test_foot_point_above_the_horizon_is_refused():
    rig = default_rig()  # level at 1.2 m: the upper half of the view looks above the horizon
    view = dewarped_camera(rig.fisheye, 1280, 960, hfov_deg=120.0)
    fish_in_base, (normal, offset) = base_transforms(rig)
    with pytest.raises(PositionError, match="horizon"):
        ground_foot_point((600, 100, 50, 200), view, fish_in_base, normal, offset, SIGMA_PX)


def test_stereo_point_covariance_is_eqs_1_to_3_with_their_correlation():
    x, y, z, f, b, sm, ppx, ppy = 900.0, 700.0, 6.0, 853.0, 0.21, 0.5, 967.5, 607.5
    cov = point_covariance(x, y, z, f, b, sm, ppx, ppy, 1.0, 1.0)
    sx, sy, sz = point_sigmas(x, y, z, f, b, sm, ppx, ppy, 1.0, 1.0)
    assert np.sqrt(np.diag(cov)) == pytest.approx([sx, sy, sz], rel=1e-12)
    # Monte Carlo over disparity and pixel noise through X = (x - ppx) Z / f, Y = (y - ppy) Z / f, Z = f B / d.
    rng = np.random.default_rng(2)
    d = f * b / z + rng.normal(0, sm, 20000)
    u, v = x + rng.normal(0, 1.0, d.size), y + rng.normal(0, 1.0, d.size)
    zs = f * b / d
    pts = np.stack([(u - ppx) * zs / f, (v - ppy) * zs / f, zs])
    assert np.cov(pts) == pytest.approx(cov, rel=0.1, abs=1e-5)


def test_covariance_rotates_into_the_base_frame():
    # A level rectilinear camera: its depth (optical z) is base x, its x is base -y, its y is base -z.
    to_base = rectilinear_in_base(Mounting(1.2, 0.0))
    cov = np.diag([0.01, 0.04, 0.25])  # sigma 0.1 m across, 0.2 m vertical, 0.5 m in depth
    moved = transformed(Position(np.array([0.5, 0.0, 5.0]), cov), to_base)
    assert moved.point == pytest.approx([5.0, -0.5, 1.2])
    assert moved.covariance == pytest.approx(np.diag([0.25, 0.01, 0.04]), abs=1e-15)
    # Pitched by 30 deg: the depth variance splits between base x and z, with their covariance.
    pitched = transformed(Position(np.zeros(3), np.diag([0.0, 0.0, 1.0])), rectilinear_in_base(Mounting(4, 30)))
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    assert pitched.covariance == pytest.approx(np.array([[c * c, 0, -c * s], [0, 0, 0], [-c * s, 0, s * s]]),
                                               abs=1e-12)


def test_heading_is_the_direction_of_motion_else_facing_the_rig():
    rig = np.array([0.0, 0.0, 1.2])
    headings = Headings(window_s=1.0, min_speed=0.3)
    # Standing at (3, 3): faces the rig at the origin, yaw atan2(-3, -3) = -135 deg.
    for k in range(12):
        yaw, moved = headings.update(1, 0.1 * k, (3.0, 3.0, 0.0), rig)
    assert moved is None and yaw == pytest.approx(math.radians(-135))
    # Walking along +y at 1 m/s: after half a window the direction of motion, +90 deg.
    for k in range(8):
        yaw, moved = headings.update(2, 0.1 * k, (2.0, 0.1 * k, 0.0), rig)
    assert yaw == pytest.approx(math.pi / 2) and moved == pytest.approx(0.7)
    # A new track's first noisy step (0.2 m in 0.1 s) is no motion yet: it faces the rig (at -x from it).
    headings.update(3, 0.0, (4.0, 0.0, 0.0), rig)
    yaw, moved = headings.update(3, 0.1, (4.0, 0.2, 0.0), rig)
    assert moved is None and yaw == pytest.approx(math.atan2(-0.2, -4.0))
    # Slower than the threshold (0.1 m/s): facing the rig.
    for k in range(11):
        yaw, moved = headings.update(4, 0.1 * k, (5.0 + 0.01 * k, 0.0, 0.0), rig)
    assert moved is None and yaw == pytest.approx(math.pi)
    # Time going back (a bag loop) restarts the history instead of inventing a motion.
    yaw, moved = headings.update(2, 0.0, (9.0, 9.0, 0.0), rig)
    assert moved is None
    # So does another source of positions (stereo after ground points: their biases differ).
    for k in range(8):
        headings.update(5, 0.1 * k, (2.0, 0.1 * k, 0.0), rig, "ground")
    yaw, moved = headings.update(5, 0.8, (2.3, 0.8, 0.0), rig, "stereo")
    assert moved is None


def test_ground_plane_from_the_mounting_in_the_base_frame_is_z_0():
    for mounting in (Mounting(1.2, 0.0), Mounting(4.0, 30.0)):
        t = rectilinear_in_base(mounting)
        normal, offset = ground_plane_in(t, mounting_ground(mounting, np.eye(3)).normal, mounting.height_m)
        assert normal == pytest.approx([0, 0, 1], abs=1e-12) and offset == pytest.approx(0.0, abs=1e-12)
    # A base frame whose origin is 0.3 m above the ground (e.g. a URDF's base_link): the ground is z = -0.3.
    t = Transform(rectilinear_in_base(Mounting(1.2, 0.0)).rotation, [0.1, 0.0, 0.9])
    normal, offset = ground_plane_in(t, mounting_ground(Mounting(1.2, 0.0), np.eye(3)).normal, 1.2)
    assert normal == pytest.approx([0, 0, 1]) and offset == pytest.approx(0.3)
