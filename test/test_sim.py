"""Simulator: rendered geometry against independent projections and intersections, textures,
noise, determinism, scenario files."""
import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from bifocal_reid_ros.rig.rig import Mounting, default_rig, save_rig
from bifocal_reid_ros.sim.clutter import Obstacle
from bifocal_reid_ros.sim.render import NO_PERSON, render_pair, scaled_rig
from bifocal_reid_ros.sim.scenario import ScenarioError, iter_frames, load_scenario, with_dataset
from bifocal_reid_ros.sim.textures import (Appearance, dataset_appearance, gallery_images, orientation_for,
                                           procedural_appearance)
from bifocal_reid_ros.sim.world import PERSON_RADIUS_M, Person, WorldState

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"
R = PERSON_RADIUS_M
BASELINE = 0.21


def mounted(height, pitch, factor):
    return scaled_rig(dataclasses.replace(default_rig(), mounting=Mounting(height, pitch)), factor)


@pytest.fixture(scope="module")
def robot():
    return mounted(1.2, 0.0, 0.5)


@pytest.fixture(scope="module")
def security():
    return mounted(4.0, 30.0, 0.5)


def person(pid, x, y, height, seed=0, heading=math.pi):
    return Person(pid, x, y, heading, height, procedural_appearance(np.random.default_rng(seed)))


def to_camera(points_world, height, pitch_deg, view):
    """World (z up, x forward, y left) -> optical frame of a view, written out by hand."""
    b = math.radians(pitch_deg)
    p = np.asarray(points_world, dtype=float)
    x, y, z = p[..., 0], p[..., 1], p[..., 2] - height
    # Level camera: x_c = -y, y_c = -z, z_c = x; pitching down by b rotates (y_c, z_c).
    cam = np.stack([-y, -x * math.sin(b) - z * math.cos(b), x * math.cos(b) - z * math.sin(b)], axis=-1)
    if view == "fisheye":
        cam[..., 0] -= BASELINE  # fisheye centre at +baseline along the rectilinear x axis
    return cam


def pixel_rays(cam):
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    return cam.unproject(np.stack([u, v], axis=-1).astype(float))


def person_depth(rays, axis_cam, height_m_top, height_m_bottom):
    """Z of the first hit of camera rays with the rigid person (axis along camera y, level rig): a
    vertical cylinder whose top is a hemisphere of its radius, the pole at ``height_m_top``."""
    ax, az = axis_cam[0], axis_cam[2]
    rx, ry, rz = rays[..., 0], rays[..., 1], rays[..., 2]
    a = rx * rx + rz * rz
    b = rx * ax + rz * az
    disc = b * b - a * (ax * ax + az * az - R * R)
    shoulder = height_m_top + R  # camera y is down: the side spans y in [shoulder, y_bottom]
    centre = np.array([ax, shoulder, az])
    b_top = rays @ centre
    disc_top = b_top * b_top - np.sum(rays * rays, axis=-1) * (centre @ centre - R * R)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (b - np.sqrt(disc)) / a
        t_top = (b_top - np.sqrt(disc_top)) / np.sum(rays * rays, axis=-1)
    side = (disc >= 0) & (t > 0) & (t * ry >= shoulder) & (t * ry <= height_m_bottom)
    top = (disc_top >= 0) & (t_top > 0) & (t_top * ry <= shoulder)
    return np.minimum(np.where(side, t * rz, np.inf), np.where(top, t_top * rz, np.inf))


def top_tangent(camera_height, x, height):
    """World point at the axis' distance ``x`` straight ahead on the highest ray that grazes the round
    top (its near side seen from below, its far side from above): the top of the mask."""
    rise, distance = height - R - camera_height, math.hypot(x, height - R - camera_height)
    elevation = math.atan2(rise, x) + math.asin(R / distance)
    return np.array([[x, 0.0, camera_height + x * math.tan(elevation)]])


@pytest.mark.parametrize("view", ["fisheye", "rectilinear"])
def test_head_row_matches_projection_level_rig(robot, view):
    """Camera below the head: the top of the mask is the highest ray grazing the round top."""
    height, x = 1.75, 6.0
    y = 0.0 if view == "rectilinear" else -BASELINE  # straight ahead of the view's camera
    frame = render_pair(robot, WorldState((person("a", x, y, height),)), 500.0, np.random.default_rng(0))
    cam = robot.camera(view)
    grazing = top_tangent(1.2, x, height) + [0.0, y, 0.0]
    u, v = cam.project(to_camera(grazing, 1.2, 0.0, view))[0]
    column = frame.labels[view][:, int(round(u))]
    top_row = np.flatnonzero(column == 0)[0]
    assert abs(top_row - v) <= 1.0, (top_row, v)
    truth = frame.people[view][0]
    assert truth.box[1] == top_row


@pytest.mark.parametrize("view", ["fisheye", "rectilinear"])
def test_head_row_matches_projection_from_above(security, view):
    """Camera above the head: the top of the mask is the ray grazing the far side of the round top."""
    height, x = 1.80, 7.0
    y = 0.0 if view == "rectilinear" else -BASELINE
    frame = render_pair(security, WorldState((person("a", x, y, height),)), 500.0, np.random.default_rng(0))
    cam = security.camera(view)
    far = top_tangent(4.0, x, height) + [0.0, y, 0.0]
    u, v = cam.project(to_camera(far, 4.0, 30.0, view))[0]
    top_row = np.flatnonzero(frame.labels[view][:, int(round(u))] == 0)[0]
    assert abs(top_row - v) <= 1.0, (top_row, v)


@pytest.mark.parametrize("view, x, y, whole", [
    ("fisheye", 4.0, 0.6, True), ("rectilinear", 4.0, 0.6, True),
    ("fisheye", 1.0, -0.3, True), ("rectilinear", 1.0, -0.3, False),  # near: strong distortion / cut off
])
def test_person_mask_and_depth_match_ray_round_topped_cylinder(robot, view, x, y, whole):
    height = 1.70
    frame = render_pair(robot, WorldState((person("a", x, y, height),)), 500.0, np.random.default_rng(0))
    cam = robot.camera(view)
    axis = to_camera(np.array([x, y, 0.0]), 1.2, 0.0, view)
    expected = person_depth(pixel_rays(cam), axis, 1.2 - height, 1.2)
    mask = frame.labels[view] == 0
    hit = np.isfinite(expected)
    # Pixels whose ray grazes the silhouette may differ (float32 rays); nothing else.
    assert np.count_nonzero(mask != hit) <= 2
    both = mask & hit
    np.testing.assert_allclose(frame.depth[view][both], expected[both], rtol=1e-5)
    truth = frame.people[view][0]
    np.testing.assert_allclose(truth.foot, [-y, 1.2, x])
    np.testing.assert_allclose(truth.head, [-y, 1.2 - height, x])
    rows, cols = np.nonzero(mask)
    assert truth.box == (cols.min(), rows.min(), np.ptp(cols) + 1, np.ptp(rows) + 1)
    assert truth.pixel_count == mask.sum() and truth.fully_visible == whole and truth.visible_fraction == 1.0


@pytest.mark.parametrize("view", ["fisheye", "rectilinear"])
def test_ground_depth_matches_plane_intersection(security, view):
    frame = render_pair(security, WorldState(()), 500.0, np.random.default_rng(0))
    rays = pixel_rays(security.camera(view))
    b = math.radians(30.0)
    # Height above the ground along a ray: 4 - t * (up . ray), up = (0, -cos b, -sin b) in camera.
    with np.errstate(invalid="ignore", divide="ignore"):
        down = np.cos(b) * rays[..., 1] + np.sin(b) * rays[..., 2]
        t = 4.0 / down
    expected = np.where((down > 0) & (rays[..., 2] > 0), t * rays[..., 2], np.inf)
    depth = frame.depth[view]
    ground = np.isfinite(expected)
    assert np.array_equal(np.isfinite(depth), ground)
    np.testing.assert_allclose(depth[ground], expected[ground], rtol=1e-5)
    assert (frame.labels[view] == NO_PERSON).all() and frame.people[view] == ()


def test_fully_visible_flag_and_occlusion(robot):
    # 2 m ahead and 2.5 m left: outside the rectilinear's 48.5 deg half-width, inside the fisheye.
    side = person("side", 2.0, 2.5, 1.75)
    near, behind = person("near", 4.0, 0.0, 1.75, 1), person("behind", 8.0, 0.3, 1.95, 2)
    frame = render_pair(robot, WorldState((side, behind, near)), 500.0, np.random.default_rng(0))
    fe = {p.id: p for p in frame.people["fisheye"]}
    re = {p.id: p for p in frame.people["rectilinear"]}
    assert fe["side"].fully_visible and not re["side"].fully_visible
    # The near person (drawn last) hides the middle of the one behind it.
    assert 0.0 < re["behind"].visible_fraction < 0.7
    assert re["near"].visible_fraction == 1.0


def test_texture_is_upright_and_not_mirrored(robot):
    """Texture left/top must appear on the image left/top (seen from the rig)."""
    texture = np.zeros((128, 48, 3), np.uint8)
    texture[:, :24, 0] = 250  # left half red
    texture[:, 24:, 2] = 250  # right half blue
    texture[:64, :, 1] = 250  # top half green
    who = Person("t", 4.0, -0.5, 0.0, 1.8, Appearance((texture,), "test"))
    frame = render_pair(robot, WorldState((who,)), 500.0, np.random.default_rng(0))
    x, y, w, h = frame.people["rectilinear"][0].box
    image = frame.rectilinear.astype(float)
    left, right = image[y + h // 4, x + w // 4], image[y + h // 4, x + 3 * w // 4]
    assert left[0] > 200 > left[2] and right[2] > 200 > right[0]
    top, bottom = image[y + h // 4, x + w // 4], image[y + 3 * h // 4, x + w // 4]
    assert top[1] > 200 > bottom[1]


def test_determinism_with_seed(robot):
    world = WorldState((person("a", 5.0, 0.3, 1.7), person("b", 9.0, -1.0, 1.8, 1)))
    one = render_pair(robot, world, 200.0, np.random.default_rng(7))
    two = render_pair(robot, world, 200.0, np.random.default_rng(7))
    other = render_pair(robot, world, 200.0, np.random.default_rng(8))
    for view in ("fisheye", "rectilinear"):
        assert np.array_equal(getattr(one, view), getattr(two, view))
        assert not np.array_equal(getattr(one, view), getattr(other, view))
        assert np.array_equal(one.depth[view], other.depth[view])


def test_low_light_lowers_snr(robot):
    """SNR of the flat sky from two noise draws, against S / sqrt(S + read^2) of the model."""
    sky = (slice(20, 200), slice(100, 800))  # upper half of the level rectilinear view
    world = WorldState(())
    snr = {}
    for lux in (500.0, 5.0):
        a, b = (render_pair(robot, world, lux, np.random.default_rng(s)).rectilinear[sky].astype(float)
                for s in (1, 2))
        noise = (a - b)[..., 2].std() / math.sqrt(2.0)  # blue channel, value 220
        snr[lux] = a[..., 2].mean() / noise
        electrons = 220.0 / 255.0 * 6000.0 * min(1.0, lux / 500.0)
        assert snr[lux] == pytest.approx(electrons / math.sqrt(electrons + 36.0), rel=0.1)
    assert snr[5.0] < snr[500.0] / 5.0


def test_orientation_table():
    # Read off the PKU images: 7 front, 3 back, 1 facing image-left, 5 facing image-right.
    deg = {0: 7, 45: 6, 90: 5, 135: 4, 180: 3, -135: 2, -90: 1, -45: 8, 20: 7, 170: 3}
    assert {a: orientation_for(math.radians(a)) for a in deg} == deg


def test_dataset_textures_are_the_other_camera(shared_data, tmp_path):
    dataset = shared_data / "reid" / "pku_reid_62"
    if not dataset.is_dir():
        pytest.skip(f"needs the PKU re-id images in {dataset}")
    pid = sorted(p.name for p in dataset.iterdir() if p.is_dir())[0]

    def read(name):
        return cv2.cvtColor(cv2.imread(str(dataset / pid / name)), cv2.COLOR_BGR2RGB)

    gallery = gallery_images(dataset, pid)
    assert [g.shape for g in gallery] == [(128, 48, 3)] * 8
    assert all(np.array_equal(g, read(f"01_{o}.png")) for o, g in enumerate(gallery, 1))
    rendered = dataset_appearance(dataset, pid)
    assert all(np.array_equal(r, read(f"02_{o}.png")) for o, r in enumerate(rendered.images, 1))
    assert np.array_equal(rendered.texture(0.0), read("02_7.png"))  # walking toward the camera
    assert np.array_equal(rendered.texture(math.pi), read("02_3.png"))

    scenario_file = tmp_path / "s.yaml"
    scenario_file.write_text(SCENARIO.replace("texture: procedural", f"texture: '{pid}'")
                             + f"dataset: {dataset}\n")
    scenario = load_scenario(scenario_file)
    assert np.array_equal(scenario.appearances[0].images[6], read("02_7.png"))
    swapped = with_dataset(load_scenario(SCENARIOS / "security_4m.yaml"), dataset)
    assert len({p.texture for p in swapped.people}) == len(swapped.people)
    assert all(a.source.endswith(p.texture) for p, a in zip(swapped.people, swapped.appearances))


SCENARIO = """\
rig: {file: default, height_m: 1.5, pitch_deg: 10.0}
duration_s: 1.0
rate_hz: 4.0
lux: 100.0
seed: 3
people:
  - id: walker
    texture: procedural
    height_m: 1.7
    waypoints: [[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]]
    speed_mps: 1.0
    mode: back_and_forth
"""


@pytest.mark.parametrize("old, new, key", [
    ("lux: 100.0\n", "", "lux"),
    ("height_m: 1.7", "height_m: tall", "people[0].height_m"),
    ("mode: back_and_forth", "mode: zigzag", "people[0].mode"),
    ("id: walker", "id: 7", "people[0].id"),
    ("texture: procedural", "texture: '001'", "people[0].texture"),
    ("[3.0, 0.0], [3.0, 4.0]", "[3.0], [3.0, 4.0]", "people[0].waypoints[1]"),
    ("rate_hz: 4.0", "rate_hz: 0", "rate_hz"),
    ("pitch_deg: 10.0", "pitch_deg: 120.0", "rig.pitch_deg"),
    ("seed: 3", "seed: 3\ncolour: red", "colour"),
    ("seed: 3", "seed: 3\nclutter: [{kind: tree, position: [1.0, 1.0]}]", "clutter[0].kind"),
    ("seed: 3", "seed: 3\nclutter: [{kind: bin, position: [1.0, 1.0], size: [1.0]}]", "clutter[0]"),
    ("seed: 3", "seed: 3\nclutter: [{kind: wall}]", "clutter[0].position"),
])
def test_scenario_errors_name_file_and_key(tmp_path, old, new, key):
    path = tmp_path / "bad.yaml"
    assert old in SCENARIO
    path.write_text(SCENARIO.replace(old, new))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert str(path) in str(err.value) and f"{key}:" in str(err.value)


def test_state_at_hand_computed(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(SCENARIO)
    scenario = load_scenario(path)
    assert scenario.rig.mounting == Mounting(1.5, 10.0)
    assert np.allclose(scenario.times(), [0.0, 0.25, 0.5, 0.75])
    walker = scenario.state_at(5.0).people[0]  # 5 m along: 2 m up the second leg
    assert (walker.x, walker.y) == pytest.approx((3.0, 2.0))
    assert walker.heading_rad == pytest.approx(math.pi / 2)
    walker = scenario.state_at(10.0).people[0]  # 7 m out, 3 m back: 1 m up the second leg
    assert (walker.x, walker.y, walker.heading_rad) == pytest.approx((3.0, 1.0, -math.pi / 2))
    path.write_text(SCENARIO.replace("back_and_forth", "loop"))
    walker = load_scenario(path).state_at(9.5).people[0]  # 2.5 m into the closing 5 m leg
    assert (walker.x, walker.y) == pytest.approx((1.5, 2.0))
    assert walker.heading_rad == pytest.approx(math.atan2(-4.0, -3.0))
    path.write_text(SCENARIO.replace("back_and_forth", "once"))
    walker = load_scenario(path).state_at(100.0).people[0]
    assert (walker.x, walker.y) == pytest.approx((3.0, 4.0))


def test_scenario_rig_file_relative_to_scenario(tmp_path):
    rig = dataclasses.replace(default_rig(), translation=np.array([0.3, 0.0, 0.0]), mounting=Mounting(2.0, 5.0))
    save_rig(rig, tmp_path / "my_rig.yaml")
    path = tmp_path / "s.yaml"
    path.write_text(SCENARIO.replace("{file: default, height_m: 1.5, pitch_deg: 10.0}", "{file: my_rig.yaml}"))
    loaded = load_scenario(path).rig
    assert np.allclose(loaded.translation, [0.3, 0.0, 0.0]) and loaded.mounting == Mounting(2.0, 5.0)
    path.write_text(SCENARIO.replace("file: default", "file: missing.yaml"))
    with pytest.raises(ScenarioError, match=r"rig\.file:.*missing\.yaml"):
        load_scenario(path)


def test_shipped_scenarios_and_frames():
    walk = load_scenario(SCENARIOS / "robot_walk.yaml")
    far = walk.state_at(23.0 / 1.4).people[0]
    assert far.x == pytest.approx(25.0) and walk.rig.mounting == Mounting(1.2, 0.0)
    security = load_scenario(SCENARIOS / "security_4m.yaml")
    assert security.rig.mounting == Mounting(4.0, 30.0) and len(security.people) >= 3
    cross = load_scenario(SCENARIOS / "similar_clothing_cross.yaml")
    assert sorted(p.height_m for p in cross.people) == [1.60, 1.90]
    frames = iter_frames(cross, scaled_rig(cross.rig, 0.25))
    t, frame = next(frames)
    t2, _ = next(frames)
    assert (t, t2) == (0.0, pytest.approx(0.1))
    assert {p.id for p in frame.people["rectilinear"]} == {"short", "tall"}
    assert frame.rectilinear.shape == (304, 484, 3) and frame.rectilinear.dtype == np.uint8
    street = load_scenario(SCENARIOS / "clutter.yaml")
    kinds = {o.kind for o in street.obstacles}
    assert {"pole", "bin", "box", "wall", "bush", "sign", "car"} <= kinds and len(street.people) >= 5
    ranges = [float(np.hypot(*p.waypoints.T)[0]) for p in street.people]
    assert min(ranges) < 5.0 and max(ranges) > 20.0


def test_clutter_is_drawn_at_its_depth_occludes_people_and_is_never_a_person(robot):
    wall = Obstacle("wall", 6.0, 0.0, 0.0, (3.0, 0.2, 1.0))  # 1 m high, across the view
    behind = person("p", 9.0, 0.0, 1.75)
    frame = render_pair(robot, WorldState((behind,), 0.0, (wall,)), 500.0, np.random.default_rng(0))
    alone = render_pair(robot, WorldState((behind,)), 500.0, np.random.default_rng(0))
    cam = robot.rectilinear
    # The wall's near face is 5.9 m ahead; the pixel straight ahead 0.5 m below the camera sees it.
    u, v = round(cam.cx), round(cam.cy + cam.fy * 0.5 / 5.9)
    assert frame.depth["rectilinear"][v, u] == pytest.approx(5.9, abs=0.02)
    assert frame.labels["rectilinear"][v, u] == NO_PERSON
    truth, free = frame.people["rectilinear"][0], alone.people["rectilinear"][0]
    # The wall hides the lower part (about 1.0 of 1.75 m seen from 1.2 m up): partial occlusion.
    assert 0.2 < truth.visible_fraction < 0.8 and free.visible_fraction == pytest.approx(1.0)
    assert truth.box[3] < free.box[3]
    empty = render_pair(robot, WorldState((), 0.0, (wall,)), 500.0, np.random.default_rng(0))
    assert empty.people["rectilinear"] == () and (empty.labels["rectilinear"] == NO_PERSON).all()
