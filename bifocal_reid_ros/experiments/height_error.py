"""Experiment 4: 3D and height error versus distance under realistic conditions, against eqs. (1)-(4).

Conditions: each mounting of ``MOUNTINGS`` (robot 1.2 m level; security 4.5 m pitched 30 and
45 deg), each light level, each image region (``centre``: the person's torso at the
rectilinear image's centre column; ``border``: at ``BORDER_FRACTION`` of the half-width to
the right; optionally ``centre_occluded``: at the centre behind a wall ``WALL_SIZE_M`` that
hides the legs, ``WALL_AHEAD_M`` in front of the walking line) and each ground distance from
the rig [m].

A track: one person (stature from the realism's population, else 1.75 m; build and gait
phase drawn; clothes: a random identity of ``dataset`` when given, else procedural) walks
across the line of sight at ``WALK_MPS``, ``TRACK_FRAMES`` frames at ``RATE_HZ`` (3 s from
the first to the last), centred on the condition's position at the middle frame; the "1 s"
filter takes the middle ``SHORT_FRAMES`` (1 s of video). Track ``j`` of every
condition of a mounting is measured with that mounting's ``j``-th calibration draw (the
rig a calibration of the realism's quality would estimate), so the spread over tracks
includes the spread over calibrated rigs.

Per frame: both views rendered whole with the true rig (the detector needs the ground and
the surroundings a camera sees: on a black canvas a near person's smooth clothes join the
black into one textureless area it ignores), rectified with the estimated rig at dewarp_node's default scale (the
fisheye's, as in the graph), the person's box from the default ``stereo`` detector
(perception/stereo_detection.py, on the estimated rig; the detection overlapping the true
box by IoU >= ``MATCH_IOU`` is the person's, none is a missed frame) or, with
``boxes="true"`` (the ablation), the renderer's true box; SGM (stereo/sgm.py) on the box's
torso band (the only disparities a mounting-ground height uses), and the project's
HeightEstimator for the height and the head and foot points. HeightFilter combines the
middle 1 s and the whole 3 s of a track.

Errors: measured minus true, the head and foot points in the true rectilinear optical
frame (the estimate's frame is the estimated rig's: its rotation error is part of the
error), the height against the stature (the estimator reports the box top less the body
model's mean crown over the stature, perception/height.py; a person's own hair, soles and
gait phase differ from that mean: part of the error; with ``realism.bodies`` off the people
are rigid cylinders whose top is the stature, measured with no such correction).
Predictions: eqs. (1)-(4) with the estimator's sigma_m and head-row sigma at the condition's
true depth, head row and pitch, divided by sqrt(n frames) for the filters (independent errors).
``*_sigma_m``: standard deviation of the errors, ``*_bias_m``: their mean, ``*_rms_m``: their
root mean square.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..perception.detection import iou_matrix
from ..perception.height import TORSO_COLS, TORSO_ROWS, HeightError, HeightEstimator, HeightFilter, HeightSettings
from ..perception.stereo_detection import StereoPersonDetector, StereoRig
from ..rectify.stereo_rectify import StereoRectifier
from ..rig.precision import depth_sigma, height_sigma, lateral_sigma
from ..rig.rig import Mounting, Rig, default_rig
from ..sim.body import Body, Build, phase_at
from ..sim.clutter import Obstacle
from ..sim.realism import REALISTIC, Realism, perturb_rig
from ..sim.render import renderer_for
from ..sim.textures import dataset_appearance, dataset_identities, procedural_appearance
from ..sim.world import Person, WorldState, camera_poses
from ..stereo.geometry import StereoGeometry
from ..stereo.sgm import SgmMatcher
from .report import _pyplot
from .scene import BOX_SOURCES, DETECTOR_BOXES

MOUNTINGS = {"robot": Mounting(1.2, 0.0), "security_30": Mounting(4.5, 30.0), "security_45": Mounting(4.5, 45.0)}
LUX_LEVELS = (300.0, 1000.0)
REGIONS = ("centre", "border")
OCCLUDED = "centre_occluded"  # optional region: at the centre, walking behind a low wall
ALL_REGIONS = REGIONS + (OCCLUDED,)
WALL_SIZE_M = (3.6, 0.2, 0.8)  # along the walk, depth, height: hides the legs and shoes
WALL_AHEAD_M = 0.8             # between the walking line and the rig
DISTANCES_M = (2.0, 5.0, 10.0, 20.0)
BORDER_FRACTION = 0.75
TORSO_Z_M = 1.1
WALK_MPS = 1.0
RATE_HZ = 2.0
TRACK_FRAMES = 7    # 3 s from the first to the last frame
SHORT_FRAMES = 3    # the middle ones: 1 s of video
DEFAULT_TRACKS = 2
MATCH_IOU = 0.5


@dataclass(frozen=True)
class _Estimating:
    """What the estimating side has: the estimated rig's rectifier, geometry, estimator and detector."""

    rig: Rig
    errors: dict | None
    rectifier: StereoRectifier
    geometry: StereoGeometry
    estimator: HeightEstimator
    detector: StereoPersonDetector | None


def _estimating(rig: Rig, errors: dict | None, settings: HeightSettings, boxes: str) -> _Estimating:
    rectifier = StereoRectifier(rig)  # dewarp_node's default: the fisheye's scale
    left = rectifier.left_camera
    geometry = StereoGeometry(left.fx, left.fy, left.cx, left.cy, rectifier.baseline_m, rectifier.rotation_left)
    detector = None
    if boxes == DETECTOR_BOXES:
        detector = StereoPersonDetector(StereoRig(left, rectifier.baseline_m, rectifier.rotation_left, rig.rectilinear,
                                                  None, rig.rotation, rig.translation), rig.mounting)
    return _Estimating(rig, errors, rectifier, geometry, HeightEstimator(rig.rectilinear, rig.mounting, settings),
                       detector)


def _compact(errors: dict | None) -> dict | None:
    if errors is None:
        return None
    return {"reprojection_rms_px": errors["rectilinear"]["reprojection_rms_px"],
            "rotation_deg": errors["rotation_deg"],
            "translation_mm": float(np.linalg.norm(errors["translation_mm"])),
            "pitch_deg": errors["pitch_deg"], "height_mm": errors["height_mm"]}


def region_azimuth(rig: Rig, distance: float, region: str) -> float:
    """Ground azimuth [rad, left positive] at which a torso ``distance`` m away shows in ``region``."""
    if region in ("centre", OCCLUDED):
        target = rig.rectilinear.cx
    elif region == "border":
        target = rig.rectilinear.cx + BORDER_FRACTION * (rig.rectilinear.width / 2.0)
    else:
        raise ValueError(f"region: expected one of {', '.join(ALL_REGIONS)}, got {region!r}")
    pose = camera_poses(rig)["rectilinear"]

    def column(azimuth: float) -> float:
        point = pose.to_camera([distance * math.cos(azimuth), distance * math.sin(azimuth), TORSO_Z_M])
        return float(rig.rectilinear.project(point[None])[0, 0])
    low, high = -1.4, 1.4  # the column falls as the azimuth turns left
    for _ in range(40):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if column(mid) > target else (low, mid)
    return 0.5 * (low + high)


def _person_box(est: _Estimating, left: np.ndarray, right: np.ndarray, rectilinear: np.ndarray, truth_box):
    """Return the person's box: the true one, or the detection overlapping it by ``MATCH_IOU`` (None: missed)."""
    if est.detector is None:
        return truth_box
    found = [d.box for d in est.detector.detect(left, right, rectilinear)["rectilinear"]]
    if not found:
        return None
    iou = iou_matrix(found, [truth_box])[:, 0]
    best = int(np.argmax(iou))
    return found[best] if iou[best] >= MATCH_IOU else None


def _measure(est: _Estimating, matcher: SgmMatcher, left: np.ndarray, right: np.ndarray, box) -> "object | None":
    try:
        x0, y0, x1, y1 = est.estimator.rectified_box(box, est.geometry, left.shape[1], left.shape[0])
        w, h = x1 - x0, y1 - y0
        band = (x0 + TORSO_COLS[0] * w, y0 + TORSO_ROWS[0] * h, x0 + TORSO_COLS[1] * w, y0 + TORSO_ROWS[1] * h)
        disparity = matcher.compute_boxes(left, right, [band])
        return est.estimator.measure(disparity, est.geometry, box, matcher.params.min_disparity)
    except HeightError:
        return None


def _track(true_rig: Rig, est: _Estimating, matcher: SgmMatcher, realism: Realism, lux: float, centre: np.ndarray,
           occluded: bool, rng: np.random.Generator, dataset=None) -> list:
    """(time, measurement or None, truth, detected) per frame of one track walking across the line of sight.

    ``detected``: the person had a box (always with true boxes).
    """
    stature = float(rng.normal(realism.heights.mean_m, realism.heights.sigma_m)) if realism.heights else 1.75
    build = Build.draw(rng)
    if dataset is None:
        appearance = procedural_appearance(rng)
    else:
        identities = dataset_identities(dataset)
        appearance = dataset_appearance(dataset, identities[int(rng.integers(len(identities)))])
    sight = centre / np.linalg.norm(centre)
    direction = np.array([-sight[1], sight[0]]) * (1.0 if rng.random() < 0.5 else -1.0)
    heading = math.atan2(direction[1], direction[0])
    phase0 = rng.uniform(0.0, 2.0 * math.pi)
    times = (np.arange(TRACK_FRAMES) - (TRACK_FRAMES - 1) / 2.0) / RATE_HZ
    obstacles = ()
    if occluded:
        x, y = centre - WALL_AHEAD_M * sight
        # A box's width lies along its yaw's y axis: the wall runs along the walk.
        obstacles = (Obstacle("box", float(x), float(y), heading - math.pi / 2, WALL_SIZE_M),)
    renderer = renderer_for(true_rig, realism.sensor)
    out = []
    for t in times:
        x, y = centre + t * WALK_MPS * direction
        body = Body(build, phase0 + phase_at(WALK_MPS * (t - times[0]), stature)) if realism.bodies else None
        person = Person("p", float(x), float(y), heading, stature, appearance, body)
        frame = renderer.render(WorldState((person,), float(t), obstacles), lux, rng)
        truths = frame.people["rectilinear"]
        if not truths:
            out.append((float(t), None, None, False))
            continue
        left, right = est.rectifier.apply(frame.rectilinear, frame.fisheye)
        box = _person_box(est, left, right, frame.rectilinear, truths[0].box)
        out.append((float(t), None if box is None else _measure(est, matcher, left, right, box), truths[0],
                    box is not None))
    return out


def _stats(values) -> dict:
    v = np.asarray(values, dtype=np.float64)
    nan = float("nan")
    return {"sigma": float(np.std(v, ddof=1)) if v.size > 1 else nan, "bias": float(np.mean(v)) if v.size else nan,
            "rms": float(np.sqrt(np.mean(v ** 2))) if v.size else nan, "n": int(v.size)}


def _filtered(track, start_s: float, end_s: float) -> float | None:
    """Filter the track's measurements with start_s <= t <= end_s; the filtered height's error."""
    f, last = HeightFilter(max_age_s=math.inf), None
    for t, m, truth, _ in track:
        if m is not None and start_s - 1e-9 <= t <= end_s + 1e-9:
            last = (f.update(0, t, m), truth)
    return None if last is None else last[0].height - last[1].height_m


def predicted_sigmas(rig: Rig, settings: HeightSettings, point: np.ndarray, focal_px: float | None = None) -> dict:
    """Eqs. (1)-(4) for a head at ``point`` (true rectilinear optical frame [m]): sigma of X, Y, Z and height.

    ``focal_px``: of the rectified pair the disparity and the rows are measured in (default:
    the rectilinear's central focal length).
    """
    cam = rig.rectilinear
    f, baseline = focal_px or cam.central_fx, rig.baseline_m
    u, v = cam.project(point[None])[0]
    z = float(point[2])
    # The pixel offsets from the principal point, at the measuring focal length.
    x_px, y_px = (u - cam.cx) * f / cam.central_fx, (v - cam.cy) * f / cam.central_fy
    sigma_z = float(depth_sigma(z, f, baseline, settings.sigma_m_px))
    sigma_x = float(lateral_sigma(x_px, z, f, sigma_z, settings.sigma_row_px))
    sigma_y = float(lateral_sigma(y_px, z, f, sigma_z, settings.sigma_row_px))
    return {"x": sigma_x, "y": sigma_y, "z": sigma_z,
            "height": float(height_sigma(rig.mounting.pitch_deg, sigma_z, sigma_y))}


def run_height_error(distances=DISTANCES_M, mountings=tuple(MOUNTINGS), lux_levels=LUX_LEVELS, regions=REGIONS,
                     tracks: int = DEFAULT_TRACKS, seed: int = 0, realism: Realism = REALISTIC,
                     settings: HeightSettings = HeightSettings(), boxes: str = DETECTOR_BOXES, dataset=None,
                     progress=None) -> list[dict]:
    """One dict per (mounting, lux, region, distance): measured error statistics and eqs. (1)-(4).

    ``boxes``: "detector" (the default stereo detector) or "true" (the ablation);
    ``dataset``: PKU-layout folder whose identities the people wear (None: procedural).
    Keys: distance_m, region, mounting, mounting_height_m, pitch_deg, lux, boxes, tracks, frames,
    missed (frames without the person's box), failed (frames without a height, missed ones
    included), single_sigma_m (and _bias_m, _rms_m), track_1s_sigma_m, track_3s_sigma_m (and
    their _bias_m, _rms_m, _n), predicted_sigma_m, predicted_track_1s_sigma_m,
    predicted_track_3s_sigma_m, head_error_m / foot_error_m ({x, y, z}: {sigma, bias, rms,
    n}), predicted_head_sigma_m ({x, y, z}), calibration_errors (per track draw, or None).
    """
    if boxes not in BOX_SOURCES:
        raise ValueError(f"boxes: expected one of {', '.join(BOX_SOURCES)}, got {boxes!r}")
    if tracks < 2:
        raise ValueError(f"tracks: need >= 2 per condition for a spread, got {tracks!r}")
    unknown = [m for m in mountings if m not in MOUNTINGS]
    if unknown:
        raise ValueError(f"mountings: unknown {unknown} (known: {', '.join(MOUNTINGS)})")
    if not realism.bodies:  # the rigid cylinders' top is the stature: no hair, soles or gait
        settings = dataclasses.replace(settings, crown_over_stature_m=0.0)
    matcher = SgmMatcher()
    rows = []
    total = len(mountings) * len(lux_levels) * len(regions) * len(distances) * tracks
    done = 0
    for mi, name in enumerate(mountings):
        true_rig = dataclasses.replace(default_rig(), mounting=MOUNTINGS[name])
        draws = []
        for j in range(tracks):
            if realism.calibration is None:
                draws.append(_estimating(true_rig, None, settings, boxes))
            else:
                rig, errors = perturb_rig(true_rig, realism.calibration, np.random.default_rng([seed, mi, j]))
                draws.append(_estimating(rig, errors, settings, boxes))
        for li, lux in enumerate(lux_levels):
            for ri, region in enumerate(regions):
                for di, distance in enumerate(distances):
                    azimuth = region_azimuth(true_rig, distance, region)
                    centre = distance * np.array([math.cos(azimuth), math.sin(azimuth)])
                    per_track = []
                    for j in range(tracks):
                        rng = np.random.default_rng([seed, mi, li, ri, di, j])
                        per_track.append(_track(true_rig, draws[j], matcher, realism, lux, centre,
                                                region == OCCLUDED, rng, dataset))
                        done += 1
                        if progress:
                            progress(done, total, "height error")
                    rows.append(_row(name, true_rig, lux, region, distance, per_track, draws, settings, boxes))
    return rows


def _row(name, rig, lux, region, distance, per_track, draws, settings, boxes) -> dict:
    measured = [(m, truth) for track in per_track for _, m, truth, _ in track if m is not None]
    failed = sum(1 for track in per_track for _, m, _, _ in track if m is None)
    missed = sum(1 for track in per_track for _, _, _, detected in track if not detected)
    heights = [m.height - truth.height_m for m, truth in measured]
    head = {axis: _stats([m.head[k] - truth.head[k] for m, truth in measured]) for k, axis in enumerate("xyz")}
    foot = {axis: _stats([m.foot[k] - truth.foot[k] for m, truth in measured]) for k, axis in enumerate("xyz")}
    half_short = (SHORT_FRAMES - 1) / 2.0 / RATE_HZ
    short = [e for track in per_track if (e := _filtered(track, -half_short, half_short)) is not None]
    whole = [e for track in per_track if (e := _filtered(track, -math.inf, math.inf)) is not None]
    # The prediction at the middle frame's true head (every track's middle frame is at the condition's spot).
    middle = [truth for track in per_track for t, _, truth, _ in track if truth is not None and abs(t) < 1e-9]
    predicted = predicted_sigmas(rig, settings, middle[0].head, draws[0].geometry.fx) if middle else None
    nan = float("nan")
    single, s1, s3 = _stats(heights), _stats(short), _stats(whole)
    p = predicted["height"] if predicted else nan
    return {"distance_m": float(distance), "region": region, "mounting": name,
            "mounting_height_m": rig.mounting.height_m, "pitch_deg": rig.mounting.pitch_deg, "lux": float(lux),
            "boxes": boxes, "tracks": len(per_track), "frames": sum(len(t) for t in per_track), "missed": missed,
            "failed": failed,
            "single_sigma_m": single["sigma"], "single_bias_m": single["bias"], "single_rms_m": single["rms"],
            "track_1s_sigma_m": s1["sigma"], "track_1s_bias_m": s1["bias"], "track_1s_rms_m": s1["rms"],
            "track_1s_n": s1["n"],
            "track_3s_sigma_m": s3["sigma"], "track_3s_bias_m": s3["bias"], "track_3s_rms_m": s3["rms"],
            "track_3s_n": s3["n"],
            "predicted_sigma_m": p, "predicted_track_1s_sigma_m": p / math.sqrt(SHORT_FRAMES),
            "predicted_track_3s_sigma_m": p / math.sqrt(TRACK_FRAMES),
            "head_error_m": head, "foot_error_m": foot,
            "predicted_head_sigma_m": {k: predicted[k] for k in "xyz"} if predicted else None,
            "calibration_errors": [_compact(d.errors) for d in draws] if draws[0].errors else None}


def _mm(value) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{1e3 * value:.0f}"


def height_error_markdown(rows: list[dict]) -> str:
    """Tables: the height errors per condition, then the head and foot point errors."""
    header = ["mounting", "lux", "region", "distance [m]", "frames (missed, failed)", "single σ / bias [mm]",
              "1 s σ / bias [mm]", "3 s σ / bias [mm]", "eq. (4) σ single / 1 s / 3 s [mm]"]
    lines = ["Height error (measured − stature) per condition; σ: standard deviation, bias: mean; missed: frames "
             "without the person's box, failed: frames without a height (missed ones included).", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        lines.append("| " + " | ".join([
            r["mounting"], f"{r['lux']:.0f}", r["region"], f"{r['distance_m']:g}",
            f"{r['frames']} ({r['missed']}, {r['failed']})",
            f"{_mm(r['single_sigma_m'])} / {_mm(r['single_bias_m'])}",
            f"{_mm(r['track_1s_sigma_m'])} / {_mm(r['track_1s_bias_m'])}",
            f"{_mm(r['track_3s_sigma_m'])} / {_mm(r['track_3s_bias_m'])}",
            f"{_mm(r['predicted_sigma_m'])} / {_mm(r['predicted_track_1s_sigma_m'])} / "
            f"{_mm(r['predicted_track_3s_sigma_m'])}"]) + " |")
    points = [f"{p} {a} σ / bias [mm]" for p in ("head", "foot") for a in "XYZ"]
    header = ["mounting", "lux", "region", "distance [m]"] + points + ["eqs. (1)-(3) head σ X / Y / Z [mm]"]
    lines += ["", "Head and foot point errors (single measurements, true rectilinear optical frame: X right, "
              "Y down, Z forward).", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        points = [f"{_mm(r[k][a]['sigma'])} / {_mm(r[k][a]['bias'])}" for k in ("head_error_m", "foot_error_m")
                  for a in "xyz"]
        p = r["predicted_head_sigma_m"] or {}
        lines.append("| " + " | ".join([r["mounting"], f"{r['lux']:.0f}", r["region"], f"{r['distance_m']:g}"] +
                                       points + [" / ".join(_mm(p.get(a)) for a in "xyz")]) + " |")
    return "\n".join(lines)


def height_error_plot(rows: list[dict], path) -> None:
    """Per mounting: RMS height error versus distance (single, 1 s, 3 s) against eq. (4)'s sigma."""
    plt = _pyplot()
    mountings = list(dict.fromkeys(r["mounting"] for r in rows))
    fig, axes = plt.subplots(1, len(mountings), figsize=(5 * len(mountings), 4.2), squeeze=False)
    for ax, name in zip(axes[0], mountings):
        for (lux, region), style in zip(sorted({(r["lux"], r["region"]) for r in rows if r["mounting"] == name}),
                                        ("o-", "s-", "^-", "v-")):
            at = sorted((r for r in rows if r["mounting"] == name and r["lux"] == lux and r["region"] == region),
                        key=lambda r: r["distance_m"])
            d = [r["distance_m"] for r in at]
            line, = ax.plot(d, [1e3 * r["single_rms_m"] for r in at], style, label=f"{lux:.0f} lx {region}: single")
            ax.plot(d, [1e3 * r["track_3s_rms_m"] for r in at], style, mfc="none", color=line.get_color(), alpha=0.6,
                    label=f"{lux:.0f} lx {region}: 3 s track")
        ref = sorted((r["distance_m"], r["predicted_sigma_m"], r["predicted_track_3s_sigma_m"])
                     for r in rows if r["mounting"] == name and r["region"] == "centre")
        ax.plot([p[0] for p in ref], [1e3 * p[1] for p in ref], "k--", lw=1, label="eq. (4) σ single (centre)")
        ax.plot([p[0] for p in ref], [1e3 * p[2] for p in ref], "k:", lw=1, label="eq. (4) σ/√n 3 s (centre)")
        pitch = next(r["pitch_deg"] for r in rows if r["mounting"] == name)
        height = next(r["mounting_height_m"] for r in rows if r["mounting"] == name)
        ax.set_title(f"{name} ({height:g} m, {pitch:g}°)")
        ax.set_xlabel("distance [m]")
        ax.set_ylabel("RMS height error [mm]")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
