"""Scenario files: rig, timing, light, and people walking along waypoints.

YAML fields (paths relative to the scenario file)::

    rig: {file: default | <rig params file>, height_m: <m, optional>, pitch_deg: <deg, optional>}
    duration_s: <s>          rate_hz: <Hz>          lux: <lx>          seed: <int>
    dataset: <PKU-layout dir, optional>
    people:
      - id: <string>
        texture: procedural | <dataset person id, a string>
        clothing: {shirt: [r, g, b], trousers: [r, g, b]}   # optional, procedural only
        height_m: <m>
        waypoints: [[x, y], ...]   # metres on the ground, x forward from the rig, y left
        speed_mps: <m/s>
        mode: once | loop | back_and_forth
        heading_deg: <deg>         # optional, a single waypoint only (default: facing the rig)
    realism: ideal | realistic | {calibration: <switch>, bodies: <bool>, heights: <switch>, light: <bool>}
                                   # optional (absent: ideal); sim/realism.py. A <switch> is true (the
                                   # preset's values), false, or a mapping of its parameters:
                                   # calibration {reprojection_rms_px, rotation_deg, translation_mm,
                                   # pitch_deg, height_mm}, heights {mean_m, sigma_m}; omitted: off
    clutter:                       # optional static objects (sim/clutter.py)
      - kind: pole | bin | box | wall | bush | sign | car
        position: [x, y]           # metres on the ground
        yaw_deg: <deg>             # optional, boxes' rotation about the vertical
        size: [...]                # optional: [width, depth, height] (box, wall, car),
                                   # [radius, height] (pole, bin, bush), [height] (sign)

People move at constant speed along the piecewise-linear path, heading along the segment.
With realism, ``rig`` is the true rig the renderer uses and ``estimated_rig`` the one the
estimating side is given (camera_node advertises it); ``calibration_errors`` are the
perturbation drawn between them. Per-person draws (statures, builds) and the calibration
draw come from generators seeded with the scenario seed, so adding people keeps the rest.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import yaml

from ..rig.rig import Mounting, Rig, default_rig, load_rig
from .body import Body, Build, phase_at
from .clutter import KINDS, Obstacle
from .realism import IDEAL, PRESETS, REALISTIC, CalibrationQuality, PopulationHeights, Realism, perturb_rig
from .render import SimFrame, renderer_for
from .textures import dataset_appearance, dataset_identities, procedural_appearance
from .world import Person, WorldState

MODES = ("once", "loop", "back_and_forth")
PROCEDURAL = "procedural"
# (required keys, optional keys) per mapping
_TOP_KEYS = ({"rig", "duration_s", "rate_hz", "lux", "seed", "people"}, {"dataset", "clutter", "realism"})
_REALISM_KEYS = (set(), {"calibration", "bodies", "heights", "light"})
_CLUTTER_KEYS = ({"kind", "position"}, {"yaw_deg", "size"})
_RIG_KEYS = ({"file"}, {"height_m", "pitch_deg"})
_PERSON_KEYS = ({"id", "texture", "height_m", "waypoints", "speed_mps", "mode"}, {"clothing", "heading_deg"})
_CLOTHING_KEYS = ({"shirt", "trousers"}, set())


class ScenarioError(ValueError):
    """Invalid scenario file; the message names the file, the key and the value."""


@dataclass(frozen=True, eq=False)
class PersonPath:
    """One person's walk: waypoints (N, 2) [m], constant speed, repetition mode."""

    id: str
    texture: str
    height_m: float
    waypoints: np.ndarray
    speed_mps: float
    mode: str
    heading_rad: float | None = None

    def walking_at(self, t: float) -> bool:
        """Whether the person is moving at time ``t`` [s] (a 'once' walk ends at its last waypoint)."""
        if len(self.waypoints) == 1 or self.speed_mps == 0:
            return False
        if self.mode != "once":
            return True
        return self.speed_mps * t < float(np.sum(np.hypot(*np.diff(self.waypoints, axis=0).T)))

    def pose_at(self, t: float) -> tuple[float, float, float]:
        """(x, y, heading) at time ``t`` >= 0 [s]."""
        points = self.waypoints
        if len(points) == 1:
            x, y = points[0]
            heading = self.heading_rad if self.heading_rad is not None else math.atan2(-y, -x)
            return float(x), float(y), heading
        if self.mode == "loop":
            points = np.vstack([points, points[:1]])
        steps = np.diff(points, axis=0)
        lengths = np.hypot(steps[:, 0], steps[:, 1])
        starts = np.concatenate([[0.0], np.cumsum(lengths)])
        total = starts[-1]
        s, backwards = self.speed_mps * t, False
        if self.mode == "once":
            s = min(s, total)
        elif self.mode == "loop":
            s = math.fmod(s, total)
        else:
            s = math.fmod(s, 2.0 * total)
            if s > total:
                s, backwards = 2.0 * total - s, True
        i = int(np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(lengths) - 1))
        x, y = points[i] + (s - starts[i]) / lengths[i] * steps[i]
        heading = math.atan2(steps[i, 1], steps[i, 0]) + (math.pi if backwards else 0.0)
        return float(x), float(y), math.atan2(math.sin(heading), math.cos(heading))


@dataclass(frozen=True, eq=False)
class Scenario:
    """A loaded, validated scenario (see the module docstring)."""

    path: Path
    rig: Rig
    duration_s: float
    rate_hz: float
    lux: float
    seed: int
    dataset: Path | None
    people: tuple
    appearances: tuple
    obstacles: tuple = ()
    realism: Realism = IDEAL
    estimated_rig: Rig | None = None  # None: the rig itself (exact calibration)
    calibration_errors: dict | None = None
    builds: tuple = ()                 # per person, with realism's bodies

    @property
    def advertised_rig(self) -> Rig:
        """The rig the estimating side is given (the calibration)."""
        return self.estimated_rig if self.estimated_rig is not None else self.rig

    def times(self) -> np.ndarray:
        """Frame times [s]: 0, 1/rate, ... up to (not including) duration."""
        return np.arange(int(math.floor(self.duration_s * self.rate_hz + 1e-9))) / self.rate_hz

    def state_at(self, t: float) -> WorldState:
        """Positions and headings of everybody at time ``t`` [s]."""
        if not (math.isfinite(t) and t >= 0):
            raise ValueError(f"t: expected a time >= 0 s, got {t!r}")
        people = []
        for i, (path, appearance) in enumerate(zip(self.people, self.appearances)):
            x, y, heading = path.pose_at(t)
            body = None
            if self.builds:
                phase = phase_at(path.speed_mps * t, path.height_m) if path.walking_at(t) else None
                body = Body(self.builds[i], phase)
            people.append(Person(path.id, x, y, heading, path.height_m, appearance, body))
        return WorldState(tuple(people), float(t), self.obstacles)


class _Checker:
    """Field validation that reports ``<file>: <key>: <problem> (got <value>)``."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, problem: str, value):
        raise ScenarioError(f"{self.path}: {key}: {problem} (got {value!r})")

    def mapping(self, doc, key: str, keys: tuple) -> dict:
        required, optional = keys
        if not isinstance(doc, dict):
            self.fail(key or "<top level>", "expected a mapping", doc)
        prefix = f"{key}." if key else ""
        allowed = required | optional
        for k in doc:
            if k not in allowed:
                self.fail(f"{prefix}{k}", f"unknown key (allowed: {', '.join(sorted(allowed))})", doc[k])
        for k in sorted(required):
            if k not in doc:
                self.fail(f"{prefix}{k}", "missing", None)
        return doc

    def number(self, value, key: str, minimum: float = -math.inf, strict: bool = False) -> float:
        ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
        if not ok or value < minimum or (strict and value == minimum):
            bound = f" {'>' if strict else '>='} {minimum:g}" if math.isfinite(minimum) else ""
            self.fail(key, f"expected a finite number{bound}", value)
        return float(value)

    def string(self, value, key: str, hint: str = "") -> str:
        if not isinstance(value, str) or not value:
            self.fail(key, f"expected a non-empty string{hint}", value)
        return value

    def rgb(self, value, key: str) -> tuple:
        if not isinstance(value, list) or len(value) != 3 or \
                not all(not isinstance(c, bool) and isinstance(c, (int, float)) and 0 <= c <= 255 for c in value):
            self.fail(key, "expected [r, g, b] with values in 0..255", value)
        return tuple(float(c) for c in value)

    def waypoints(self, value, key: str) -> np.ndarray:
        if not isinstance(value, list) or not value:
            self.fail(key, "expected a non-empty list of [x, y]", value)
        for i, p in enumerate(value):
            if not isinstance(p, list) or len(p) != 2:
                self.fail(f"{key}[{i}]", "expected [x, y]", p)
            for c in p:
                self.number(c, f"{key}[{i}]")
        points = np.array(value, dtype=np.float64)
        if len(points) > 1 and not np.all(np.hypot(*np.diff(points, axis=0).T) > 0):
            self.fail(key, "consecutive waypoints must differ", value)
        return points


def _load_rig(check: _Checker, doc, base: Path) -> Rig:
    spec = check.mapping(doc, "rig", _RIG_KEYS)
    source = check.string(spec["file"], "rig.file", " (a rig file or 'default')")
    if source == "default":
        rig = default_rig()
    else:
        try:
            rig = load_rig(base / source)
        except ValueError as exc:
            check.fail("rig.file", f"cannot load rig: {exc}", source)
    height = check.number(spec.get("height_m", rig.mounting.height_m), "rig.height_m", 0.0, strict=True)
    pitch = check.number(spec.get("pitch_deg", rig.mounting.pitch_deg), "rig.pitch_deg")
    if abs(pitch) > 90:
        check.fail("rig.pitch_deg", "expected a pitch within [-90, 90] deg", pitch)
    return dataclasses.replace(rig, mounting=Mounting(height, pitch))


def _person(check: _Checker, doc, index: int) -> tuple[PersonPath, tuple | None]:
    key = f"people[{index}]"
    spec = check.mapping(doc, key, _PERSON_KEYS)
    mode = spec["mode"]
    if mode not in MODES:
        check.fail(f"{key}.mode", f"expected one of {', '.join(MODES)}", mode)
    texture = check.string(spec["texture"], f"{key}.texture", " ('procedural' or a quoted dataset person id)")
    waypoints = check.waypoints(spec["waypoints"], f"{key}.waypoints")
    heading = None
    if "heading_deg" in spec:
        if len(waypoints) != 1:
            check.fail(f"{key}.heading_deg", "only for a person standing at a single waypoint", spec["heading_deg"])
        heading = math.radians(check.number(spec["heading_deg"], f"{key}.heading_deg"))
    clothing = None
    if "clothing" in spec:
        if texture != PROCEDURAL:
            check.fail(f"{key}.clothing", "only for texture 'procedural'", spec["clothing"])
        c = check.mapping(spec["clothing"], f"{key}.clothing", _CLOTHING_KEYS)
        clothing = (check.rgb(c["shirt"], f"{key}.clothing.shirt"),
                    check.rgb(c["trousers"], f"{key}.clothing.trousers"))
    path = PersonPath(
        id=check.string(spec["id"], f"{key}.id", " (quote numeric ids)"),
        texture=texture,
        height_m=check.number(spec["height_m"], f"{key}.height_m", 0.0, strict=True),
        waypoints=waypoints,
        speed_mps=check.number(spec["speed_mps"], f"{key}.speed_mps", 0.0),
        mode=mode,
        heading_rad=heading)
    return path, clothing


def _obstacle(check: _Checker, doc, index: int) -> Obstacle:
    key = f"clutter[{index}]"
    spec = check.mapping(doc, key, _CLUTTER_KEYS)
    if spec["kind"] not in KINDS:
        check.fail(f"{key}.kind", f"expected one of {', '.join(KINDS)}", spec["kind"])
    position = check.waypoints([spec["position"]], f"{key}.position")[0] \
        if isinstance(spec["position"], list) else check.fail(f"{key}.position", "expected [x, y]", spec["position"])
    size = None
    if "size" in spec:
        if not isinstance(spec["size"], list):
            check.fail(f"{key}.size", "expected a list of numbers", spec["size"])
        size = tuple(check.number(v, f"{key}.size", 0.0, strict=True) for v in spec["size"])
    yaw = math.radians(check.number(spec.get("yaw_deg", 0.0), f"{key}.yaw_deg"))
    try:
        return Obstacle(spec["kind"], float(position[0]), float(position[1]), yaw, size, seed=index)
    except ValueError as exc:
        check.fail(key, str(exc), doc)


def _realism(check: _Checker, doc) -> Realism:
    if doc is None:
        return IDEAL
    if isinstance(doc, str):
        if doc not in PRESETS:
            check.fail("realism", f"expected one of {', '.join(PRESETS)} or a mapping of switches", doc)
        return PRESETS[doc]
    spec = check.mapping(doc, "realism", _REALISM_KEYS)

    def switch(key: str, kind):
        value = spec.get(key, False)
        if isinstance(value, bool):
            return getattr(REALISTIC, key) if value else None
        fields = {f.name for f in dataclasses.fields(kind)}
        params = check.mapping(value, f"realism.{key}", (set(), fields))
        return kind(**{k: check.number(v, f"realism.{key}.{k}", 0.0) for k, v in params.items()})

    for key in ("bodies", "light"):
        if not isinstance(spec.get(key, False), bool):
            check.fail(f"realism.{key}", "expected true or false", spec[key])
    return Realism(switch("calibration", CalibrationQuality), bool(spec.get("bodies", False)),
                   switch("heights", PopulationHeights), bool(spec.get("light", False)))


def _apply_realism(scenario: "Scenario") -> "Scenario":
    """Apply the realism's draws to the scenario: statures, builds, the estimated rig."""
    realism, seed, people = scenario.realism, scenario.seed, scenario.people
    if realism.heights is not None:
        people = tuple(dataclasses.replace(p, height_m=max(0.5, float(np.random.default_rng([seed, 1000 + i]).normal(
            realism.heights.mean_m, realism.heights.sigma_m)))) for i, p in enumerate(people))
    builds = tuple(Build.draw(np.random.default_rng([seed, 2000 + i])) for i in range(len(people))) \
        if realism.bodies else ()
    estimated, errors = None, None
    if realism.calibration is not None:
        estimated, errors = perturb_rig(scenario.rig, realism.calibration, np.random.default_rng([seed, 3000]))
    return dataclasses.replace(scenario, people=people, builds=builds, estimated_rig=estimated,
                               calibration_errors=errors)


def _appearances(check: _Checker, people, clothing, seed: int, dataset: Path | None) -> tuple:
    out = []
    for i, (path, colours) in enumerate(zip(people, clothing)):
        if path.texture == PROCEDURAL:
            rng = np.random.default_rng([seed, i])  # per person, so adding people keeps the others
            out.append(procedural_appearance(rng, *(colours or (None, None))))
            continue
        if dataset is None:
            check.fail(f"people[{i}].texture", "a dataset person id needs the 'dataset' key", path.texture)
        try:
            out.append(dataset_appearance(dataset, path.texture))
        except FileNotFoundError as exc:
            check.fail(f"people[{i}].texture", f"not in the dataset: {exc}", path.texture)
    return tuple(out)


def load_scenario(path, dataset_dir=None) -> Scenario:
    """Read and validate a scenario file; ``dataset_dir`` overrides its ``dataset`` key."""
    path = Path(path)
    check = _Checker(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ScenarioError(f"{path}: cannot read scenario: {exc}") from None
    doc = check.mapping(doc, "", _TOP_KEYS)
    base = path.parent
    rig = _load_rig(check, doc["rig"], base)
    seed = doc["seed"]
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        check.fail("seed", "expected an integer >= 0", seed)
    dataset = None
    if dataset_dir is not None:
        dataset = Path(dataset_dir)
    elif doc.get("dataset") is not None:
        dataset = base / check.string(doc["dataset"], "dataset")
    if dataset is not None and not dataset.is_dir():
        check.fail("dataset", "not a directory", str(dataset))
    if not isinstance(doc["people"], list):
        check.fail("people", "expected a list of people", doc["people"])
    parsed = [_person(check, p, i) for i, p in enumerate(doc["people"])]
    people = tuple(p for p, _ in parsed)
    ids = [p.id for p in people]
    if len(set(ids)) != len(ids):
        check.fail("people", "person ids must be unique", ids)
    clutter = doc.get("clutter") or []
    if not isinstance(clutter, list):
        check.fail("clutter", "expected a list of objects", clutter)
    obstacles = tuple(_obstacle(check, c, i) for i, c in enumerate(clutter))
    return _apply_realism(Scenario(
        path=path, rig=rig, obstacles=obstacles, realism=_realism(check, doc.get("realism")),
        duration_s=check.number(doc["duration_s"], "duration_s", 0.0, strict=True),
        rate_hz=check.number(doc["rate_hz"], "rate_hz", 0.0, strict=True),
        lux=check.number(doc["lux"], "lux", 0.0, strict=True),
        seed=seed, dataset=dataset, people=people,
        appearances=_appearances(check, people, [c for _, c in parsed], seed, dataset)))


def with_dataset(scenario: Scenario, dataset_dir) -> Scenario:
    """Return the scenario with its procedural people wearing distinct data-set identities (by seed)."""
    dataset = Path(dataset_dir)
    procedural = [i for i, p in enumerate(scenario.people) if p.texture == PROCEDURAL]
    identities = dataset_identities(dataset)
    if len(identities) < len(procedural):
        raise ValueError(f"{dataset}: {len(identities)} identities for {len(procedural)} people")
    chosen = np.random.default_rng([scenario.seed, len(scenario.people)]).choice(
        identities, size=len(procedural), replace=False)
    people, appearances = list(scenario.people), list(scenario.appearances)
    for i, person_id in zip(procedural, chosen):
        people[i] = dataclasses.replace(people[i], texture=str(person_id))
        appearances[i] = dataset_appearance(dataset, str(person_id))
    return dataclasses.replace(scenario, dataset=dataset, people=tuple(people), appearances=tuple(appearances))


def iter_frames(scenario: Scenario, rig: Rig | None = None) -> Iterator[tuple[float, SimFrame]]:
    """Yield (t, frame) for every frame time, rendered with the true ``rig`` (default: the scenario's).

    Noise comes from a generator seeded with the scenario seed.
    """
    renderer = renderer_for(rig if rig is not None else scenario.rig, scenario.realism.sensor)
    rng = np.random.default_rng(scenario.seed)
    for t in scenario.times():
        yield float(t), renderer.render(scenario.state_at(float(t)), scenario.lux, rng)
