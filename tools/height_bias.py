"""Where a detector-boxed height's error comes from, from the simulator's truth (evaluation only).

Experiment 4's tracks (robot rig, 1000 lx, image centre, articulated walking people in
PKU-Reid clothes) measured four ways per frame: the exact or the estimated (calibration error)
rig, each with the renderer's true box or the stereo detector's. Printed per distance (mean ±
std [mm]): the rendered crown over the stature (hair + soles - gait drop), the estimator against
the crown with the exact rig and true box (its geometry), then with the detector's box (the box
top's part), the estimated rig's part, and the total against the stature.

    python tools/height_bias.py --distances 5,10 --tracks 3
"""
import argparse
import dataclasses
import math

import numpy as np

from bifocal_reid_ros.experiments import height_error as he
from bifocal_reid_ros.perception.height import HeightSettings
from bifocal_reid_ros.rig.rig import default_rig
from bifocal_reid_ros.sim.body import Body, Build, phase_at
from bifocal_reid_ros.sim.realism import REALISTIC, perturb_rig
from bifocal_reid_ros.sim.render import renderer_for
from bifocal_reid_ros.sim.textures import dataset_appearance, dataset_identities
from bifocal_reid_ros.sim.world import Person, WorldState
from bifocal_reid_ros.stereo.sgm import SgmMatcher


def frames(distance: float, tracks: int, dataset: str, seed: int):
    """Yield (person, rendered frame) of ``tracks`` tracks walking across the line of sight at ``distance``."""
    rig = dataclasses.replace(default_rig(), mounting=he.MOUNTINGS["robot"])
    renderer = renderer_for(rig, REALISTIC.sensor)
    ids = dataset_identities(dataset)
    azimuth = he.region_azimuth(rig, distance, "centre")
    centre = distance * np.array([math.cos(azimuth), math.sin(azimuth)])
    for j in range(tracks):
        rng = np.random.default_rng([seed, round(10 * distance), j])
        stature = float(rng.normal(REALISTIC.heights.mean_m, REALISTIC.heights.sigma_m))
        build = Build.draw(rng)
        appearance = dataset_appearance(dataset, ids[int(rng.integers(len(ids)))])
        sight = centre / np.linalg.norm(centre)
        direction = np.array([-sight[1], sight[0]]) * (1.0 if rng.random() < 0.5 else -1.0)
        heading, phase0 = math.atan2(direction[1], direction[0]), rng.uniform(0.0, 2.0 * math.pi)
        times = (np.arange(he.TRACK_FRAMES) - (he.TRACK_FRAMES - 1) / 2.0) / he.RATE_HZ
        for t in times:
            x, y = centre + t * he.WALK_MPS * direction
            body = Body(build, phase0 + phase_at(he.WALK_MPS * (t - times[0]), stature))
            person = Person("p", float(x), float(y), heading, stature, appearance, body)
            yield j, person, renderer.render(WorldState((person,), float(t)), 1000.0, rng)


def main() -> None:
    """Print the breakdown table (markdown)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--distances", default="5,10")
    p.add_argument("--tracks", type=int, default=3)
    p.add_argument("--dataset", default="../shared/data/reid/pku_reid_62")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    rig = dataclasses.replace(default_rig(), mounting=he.MOUNTINGS["robot"])
    settings = HeightSettings()
    exact = he._estimating(rig, None, settings, "detector")
    draws = [he._estimating(*perturb_rig(rig, REALISTIC.calibration, np.random.default_rng([args.seed, 0, j])),
                            settings, "detector") for j in range(args.tracks)]
    matcher = SgmMatcher()
    print("| distance [m] | frames | crown − stature | exact rig, true box − crown | exact rig, detector box − crown"
          " | estimated rig, true box − crown | estimated rig, detector box − stature (reported, after the "
          f"{1e3 * settings.crown_over_stature_m:.0f} mm crown correction) |")
    print("|---|---|---|---|---|---|---|")
    for distance in (float(d) for d in args.distances.split(",")):
        errors = {k: [] for k in ("crown", "exact_true", "exact_det", "est_true", "est_det")}
        n = 0
        for j, person, frame in frames(distance, args.tracks, args.dataset, args.seed):
            if not frame.people["rectilinear"]:
                continue
            n += 1
            truth = frame.people["rectilinear"][0]
            # The estimator reports the stature: add its correction back to compare with the crown.
            crown = person.top_m - settings.crown_over_stature_m
            errors["crown"].append(person.top_m - person.height_m)
            for name, est in (("exact", exact), ("est", draws[j])):
                left, right = est.rectifier.apply(frame.rectilinear, frame.fisheye)
                boxes = {"true": truth.box, "det": he._person_box(est, left, right, frame.rectilinear, truth.box)}
                for kind, box in boxes.items():
                    m = None if box is None else he._measure(est, matcher, left, right, box)
                    if m is None:
                        continue
                    if (name, kind) == ("est", "det"):
                        errors["est_det"].append(m.height - person.height_m)
                    else:
                        errors[f"{name}_{kind}"].append(m.height - crown)

        def cell(values):
            v = 1e3 * np.asarray(values)
            return "–" if not v.size else f"{v.mean():+.0f} ± {v.std(ddof=1) if v.size > 1 else float('nan'):.0f} " \
                                          f"({v.size})"
        print(f"| {distance:g} | {n} | " + " | ".join(cell(errors[k]) for k in errors) + " |")


if __name__ == "__main__":
    main()
