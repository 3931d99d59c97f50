"""Simulator realism switches: each changes what it should, and only when it is on."""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo

from bifocal_reid_ros.bags.storage import deserialize, read_bag
from bifocal_reid_ros.bags.scenario_bag import write_scenario_bag
from bifocal_reid_ros.rig.rig import Mounting, default_rig, save_rig
from bifocal_reid_ros.sim.body import HAIR_RANGE_M, LEG_SWING_DEG, SOLE_RANGE_M, Body, Build, leg_length_m
from bifocal_reid_ros.sim.realism import REALISTIC_SENSOR, CalibrationQuality, perturb_rig
from bifocal_reid_ros.sim.render import NO_PERSON, renderer_for, scaled_rig
from bifocal_reid_ros.sim.scenario import ScenarioError, load_scenario
from bifocal_reid_ros.sim.textures import procedural_appearance
from bifocal_reid_ros.sim.world import Person, WorldState

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"
PERSON = """
  - {{id: p{i}, texture: procedural, height_m: 1.70, waypoints: [[{x}, -2.0], [{x}, 2.0]], speed_mps: 1.4,
     mode: back_and_forth}}"""


def scenario_file(tmp_path, realism: str, people: int = 1, rig: str = "default") -> Path:
    text = (f"rig: {{file: {rig}}}\nduration_s: 2.0\nrate_hz: 10.0\nlux: 500.0\nseed: 3\n" + realism +
            "\npeople:" + "".join(PERSON.format(i=i, x=5.0 + 0.01 * i) for i in range(people)) + "\n")
    path = tmp_path / "s.yaml"
    path.write_text(text)
    return path


def rotation_angle_deg(a, b) -> float:
    return math.degrees(math.acos(np.clip((np.trace(a @ b.T) - 1.0) / 2.0, -1.0, 1.0)))


@pytest.mark.parametrize("rms", [0.2, 0.5])
def test_a_perturbed_calibration_moves_reprojected_points_by_the_stated_rms(rms):
    rig = default_rig()
    quality = CalibrationQuality(reprojection_rms_px=rms)
    estimated, errors = perturb_rig(rig, quality, np.random.default_rng(7))
    rng = np.random.default_rng(1)
    for name in ("fisheye", "rectilinear"):
        true, est = rig.camera(name), estimated.camera(name)
        pixels = rng.uniform([0, 0], [true.width - 1, true.height - 1], size=(4000, 2))
        rays = true.unproject(pixels)
        seen = np.isfinite(rays).all(axis=1) & (rays[:, 2] > 0)
        points = 4.0 * rays[seen] / np.linalg.norm(rays[seen], axis=1, keepdims=True)  # 3D points 4 m away
        shift = est.project(points) - true.project(points)
        measured = math.sqrt(np.mean(np.sum(shift ** 2, axis=1)))
        assert measured == pytest.approx(rms, rel=0.15), name
        assert errors[name]["reprojection_rms_px"] == pytest.approx(measured, rel=0.15)
    # The reported extrinsic and mounting errors are the ones applied.
    assert rotation_angle_deg(estimated.rotation, rig.rotation) == pytest.approx(errors["rotation_deg"], abs=1e-6)
    assert np.allclose((estimated.translation - rig.translation) * 1000.0, errors["translation_mm"])
    assert estimated.mounting.pitch_deg - rig.mounting.pitch_deg == pytest.approx(errors["pitch_deg"])
    assert (estimated.mounting.height_m - rig.mounting.height_m) * 1000 == pytest.approx(errors["height_mm"])


def test_calibration_errors_are_drawn_with_the_stated_sigmas():
    quality = CalibrationQuality(rotation_deg=0.1, translation_mm=2.0, pitch_deg=0.5, height_mm=20.0)
    draws = [perturb_rig(default_rig(), quality, np.random.default_rng(i))[1] for i in range(300)]
    rotation = np.array([d["rotation_vector_deg"] for d in draws])
    translation = np.array([d["translation_mm"] for d in draws])
    assert np.std(rotation) == pytest.approx(0.1, rel=0.15)
    assert np.std(translation) == pytest.approx(2.0, rel=0.15)
    assert np.std([d["pitch_deg"] for d in draws]) == pytest.approx(0.5, rel=0.15)
    assert np.std([d["height_mm"] for d in draws]) == pytest.approx(20.0, rel=0.15)


def test_scenarios_without_a_realism_key_stay_ideal():
    ideal = [p for p in SCENARIOS.glob("*.yaml") if "\nrealism:" not in p.read_text()]
    assert len(ideal) >= 4
    realistic = load_scenario(SCENARIOS / "robot_walk_realistic.yaml")
    assert realistic.calibration_errors and realistic.builds and realistic.realism.light
    for path in ideal:
        scenario = load_scenario(path)
        assert scenario.advertised_rig is scenario.rig and scenario.calibration_errors is None, path
        assert not scenario.builds and scenario.realism.sensor.nominal_lux == 500.0, path
        assert all(p.body is None for p in scenario.state_at(1.0).people), path


def test_each_switch_changes_only_its_own_part(tmp_path):
    base = load_scenario(scenario_file(tmp_path, ""))
    calibration = load_scenario(scenario_file(tmp_path, "realism: {calibration: {reprojection_rms_px: 0.4}}"))
    assert calibration.calibration_errors["rectilinear"]["reprojection_rms_px"] == pytest.approx(0.4)
    assert calibration.rig.rectilinear == base.rig.rectilinear  # rendering keeps the true rig
    assert calibration.advertised_rig.rectilinear != base.rig.rectilinear
    assert not calibration.builds and calibration.people[0].height_m == base.people[0].height_m
    bodies = load_scenario(scenario_file(tmp_path, "realism: {bodies: true}"))
    assert bodies.calibration_errors is None and bodies.people[0].height_m == base.people[0].height_m
    build = bodies.state_at(0.5).people[0].body.build
    assert HAIR_RANGE_M[0] <= build.hair_m <= HAIR_RANGE_M[1] and SOLE_RANGE_M[0] <= build.sole_m <= SOLE_RANGE_M[1]
    light = load_scenario(scenario_file(tmp_path, "realism: {light: true}"))
    assert light.realism.sensor == REALISTIC_SENSOR and light.advertised_rig is light.rig and not light.builds
    realistic = load_scenario(scenario_file(tmp_path, "realism: realistic"))
    assert realistic.calibration_errors and realistic.builds and realistic.realism.light
    for bad, key in (("realism: perfect", "realism"), ("realism: {bodies: 1}", "realism.bodies"),
                     ("realism: {calibration: {rms: 1}}", "realism.calibration.rms"),
                     ("realism: {heights: {sigma_m: -1}}", "realism.heights.sigma_m")):
        with pytest.raises(ScenarioError, match=key):
            load_scenario(scenario_file(tmp_path, bad))


def test_population_heights_have_the_stated_mean_and_sigma(tmp_path):
    n = 120
    scenario = load_scenario(scenario_file(tmp_path, "realism: {heights: {mean_m: 1.75, sigma_m: 0.08}}", n))
    heights = np.array([p.height_m for p in scenario.people])
    assert abs(heights.mean() - 1.75) < 3 * 0.08 / math.sqrt(n)
    assert np.std(heights, ddof=1) == pytest.approx(0.08, rel=0.2)


@pytest.fixture(scope="module")
def side_rig():
    return scaled_rig(dataclasses.replace(default_rig(), mounting=Mounting(1.2, 0.0)), 0.5)


def rendered_box(rig, person):
    frame = renderer_for(rig).render(WorldState((person,)), 500.0, np.random.default_rng(0))
    return frame.people["rectilinear"][0], frame.labels["rectilinear"]


def test_swinging_legs_change_the_box_width_over_a_stride(side_rig):
    distance, stature = 5.0, 1.75
    build = Build(hair_m=0.02, sole_m=0.025)
    appearance = procedural_appearance(np.random.default_rng(0))
    f = side_rig.rectilinear.fx

    def width(body):  # walking across the view (heading +y): the rig sees the side
        return rendered_box(side_rig, Person("a", distance, 0.0, math.pi / 2, stature, appearance, body))[0].box[2]
    phases = np.linspace(0.0, 2.0 * math.pi, 9)
    walking = [width(Body(build, p)) for p in phases]
    # Legs spread to +-swing: the feet span about 2 L sin(swing) more than with the legs together.
    spread_px = 2 * leg_length_m(stature, build.sole_m) * math.sin(math.radians(LEG_SWING_DEG)) * f / distance
    assert max(walking) - min(walking) > 0.6 * spread_px
    assert walking[2] - walking[0] > 0.6 * spread_px  # a quarter stride: legs spread, at 0: together
    assert width(Body(build, None)) == walking[0]  # standing: legs together, as at phase 0


def test_hair_and_shoes_raise_the_top_and_the_head_is_narrower_than_the_torso(side_rig):
    distance, stature = 5.0, 1.75
    appearance = procedural_appearance(np.random.default_rng(0))
    cylinder, _ = rendered_box(side_rig, Person("a", distance, 0.0, math.pi, stature, appearance))
    bald = rendered_box(side_rig, Person("a", distance, 0.0, math.pi, stature, appearance, Body(Build(0.0, 0.0))))
    hair, labels = rendered_box(side_rig, Person("a", distance, 0.0, math.pi, stature, appearance,
                                                 Body(Build(0.04, 0.03))))
    f = side_rig.rectilinear.fy
    # The top row moves up by (hair + sole) f / Z (level camera, small angles).
    assert bald[0].box[1] - hair.box[1] == pytest.approx(0.07 * f / distance, abs=1.5)
    # Barefoot and without hair the top is the stature on the axis, and so is the rigid person's round
    # top: its highest grazing ray passes R (1 / cos - 1) above the pole there, 1.4 mm at 5 m.
    pole_row = side_rig.rectilinear.cy - (stature - side_rig.mounting.height_m) * f / distance
    assert cylinder.box[1] - 0.5 == pytest.approx(pole_row, abs=1.5)
    assert bald[0].box[1] == pytest.approx(cylinder.box[1], abs=1.5)
    x, y, w, h = hair.box
    mine = labels[y:y + h, x:x + w] != NO_PERSON
    head_width = mine[round(0.04 * h)].sum()   # rows through the head
    torso_width = mine[round(0.35 * h)].sum()  # rows through the chest
    assert head_width < 0.6 * torso_width


def noise_sigma_dn(sensor, lux, rig, person):
    frames = [renderer_for(rig, sensor).render(WorldState((person,)), lux, np.random.default_rng(s))
              for s in (1, 2)]
    ground = (slice(rig.rectilinear.height - 60, rig.rectilinear.height - 10), slice(100, 300))
    a, b = (fr.rectilinear[ground].astype(np.float64) for fr in frames)
    return np.std(a - b) / math.sqrt(2.0), float(np.mean(a))


def test_less_light_means_more_noise_as_the_sensor_model_predicts(side_rig):
    person = Person("a", 6.0, 0.0, math.pi, 1.75, procedural_appearance(np.random.default_rng(0)))
    s = REALISTIC_SENSOR
    sigma = {}
    for lux in (300.0, 1000.0):
        measured, mean_dn = noise_sigma_dn(s, lux, side_rig, person)
        # By hand: gain g = max(nominal / lux, 1) brings the output back to the nominal level, so the
        # scene value is the output mean; S = value / 255 * full well * min(1, lux / nominal) electrons.
        gain = max(s.nominal_lux / lux, 1.0)
        electrons = mean_dn / 255.0 * s.full_well_e * min(1.0, lux / s.nominal_lux)
        predicted = gain * math.sqrt(electrons + s.read_noise_e ** 2) * 255.0 / s.full_well_e
        assert measured == pytest.approx(predicted, rel=0.15), lux
        sigma[lux] = measured
    assert sigma[300.0] > 1.5 * sigma[1000.0]


def test_camera_node_advertises_the_estimated_rig_and_renders_with_the_true_one(ros, tmp_path):
    rig = scaled_rig(default_rig(), 0.25)
    save_rig(rig, tmp_path / "rig.yaml")
    path = scenario_file(tmp_path, "realism: {calibration: true}", rig="rig.yaml")
    scenario = load_scenario(path)
    camera = ros.start("camera_node", params_file=tmp_path / "rig.yaml", params={"sim.scenario": str(path)})
    infos = ros.collect(CameraInfo, "rectilinear/camera_info")
    assert ros.wait_for(lambda: len(infos.messages) >= 1, 30, process=camera), camera.output()
    k = np.array(infos.messages[-1].k).reshape(3, 3)
    estimated, true = scenario.advertised_rig.rectilinear, rig.rectilinear
    assert np.allclose(k, estimated.K) and not np.allclose(k, true.K)
    assert scenario.rig.rectilinear == true  # the renderer's rig
    assert "calibration errors" in camera.output()


def test_a_bag_of_a_scenario_with_calibration_error_carries_the_estimated_rig(tmp_path):
    rig = scaled_rig(default_rig(), 0.25)
    save_rig(rig, tmp_path / "rig.yaml")
    scenario = load_scenario(scenario_file(tmp_path, "realism: {calibration: true}", rig="rig.yaml"))
    write_scenario_bag(scenario, tmp_path / "bag", scenario.rig, frames=1, advertised_rig=scenario.advertised_rig)
    infos = [deserialize(raw, msgtype) for topic, msgtype, _, raw in read_bag(tmp_path / "bag")
             if topic == "/rectilinear/camera_info"]
    assert len(infos) == 1
    k = np.array(infos[0].k).reshape(3, 3)
    assert np.allclose(k, scenario.advertised_rig.rectilinear.K) and not np.allclose(k, rig.rectilinear.K)
