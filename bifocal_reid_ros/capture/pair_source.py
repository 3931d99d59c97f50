"""Sources of frame pairs for the capture node: two cameras, or the rig simulator.

Polled sources (``CameraPair``, ``SimulatedPair``) are read at the node's rate:
``read_pair()`` returns ``(frames, truth)``: RGB frames per camera name and, for the
simulator, the rendered SimFrame (ground truth) - None for real cameras.

``AravisPair`` is paced by the cameras: ``next_pair(timeout)`` returns the next
``StampedPair`` (exposure time in host time, frames in the cameras' own encodings).
"""
import dataclasses
import queue
import threading
import time
from dataclasses import dataclass
from functools import partial

import numpy as np

from bifocal_reid_ros.capture.aravis import CameraSettings, StreamingCamera
from bifocal_reid_ros.capture.pairing import ClockOffset, PairMatcher
from bifocal_reid_ros.capture.sources import EndOfStream, SourceError, open_source
from bifocal_reid_ros.sim.render import renderer_for
from bifocal_reid_ros.sim.scenario import ScenarioError, load_scenario, with_dataset


class CameraPair:
    """Two frame sources (devices, videos or image folders) read one after the other, without stamps of their own."""

    def __init__(self, specs: dict, kinds: dict, loop: bool, device_settings: dict | None = None):
        self.sources = {}
        for cam, spec in specs.items():
            try:
                self.sources[cam] = open_source(spec, kinds[cam], loop, (device_settings or {}).get(cam))
            except SourceError as err:
                self.close()
                raise SourceError(f"{cam}.source: {err}") from None

    def read_pair(self):
        """Return ({camera: frame}, None): no ground truth."""
        return {cam: source.read() for cam, source in self.sources.items()}, None

    def close(self):
        """Close both sources."""
        for source in self.sources.values():
            source.close()


def simulated_scenario(scenario_path, dataset=None):
    """Return the scenario as camera_node renders it.

    The scenario as camera_node renders it: with ``dataset``, its procedural people wear
    distinct data-set identities (camera-02 images), chosen by the scenario seed.
    """
    scenario = load_scenario(scenario_path, dataset or None)
    return with_dataset(scenario, dataset) if dataset else scenario


class SimulatedPair:
    """Renders a scenario frame by frame (scenario time advances 1/scenario.rate_hz per pair)."""

    def __init__(self, scenario_path: str, dataset: str | None, loop: bool):
        try:
            self.scenario = simulated_scenario(scenario_path, dataset)
        except (ScenarioError, OSError) as err:
            raise SourceError(f"sim.scenario: {err}") from None
        self.renderer = renderer_for(self.scenario.rig, self.scenario.realism.sensor)
        self.times = self.scenario.times()
        self.loop, self._index = loop, 0
        self._rng = np.random.default_rng(self.scenario.seed)

    @property
    def rig(self):
        """Return the rig the pairs are rendered with (the true one; the calibration is ``scenario.advertised_rig``)."""
        return self.scenario.rig

    def read_pair(self):
        """Render the next scenario time; return ({camera: image}, the rendered frame with its ground truth).

        Raises EndOfStream after the last time when not looping.
        """
        if self._index >= len(self.times):
            if not self.loop or not len(self.times):
                raise EndOfStream(str(self.scenario.path))
            self._index = 0
        t = float(self.times[self._index])
        self._index += 1
        frame = self.renderer.render(self.scenario.state_at(t), self.scenario.lux, self._rng)
        return {"fisheye": frame.fisheye, "rectilinear": frame.rectilinear}, frame

    def close(self):
        """Do nothing: nothing stays open."""
        pass


@dataclass(frozen=True)
class StampedPair:
    """A pair (or a single frame while the other camera is lost) with its exposure time in host time."""

    stamp_ns: int   # exposure time in host (ROS system) time
    frames: dict    # camera name -> (pixels, encoding); one camera only while the other is lost


class AravisPair:
    """Two GenICam cameras, each streaming in its own thread, paired by exposure time.

    Frames are stamped with their device timestamps mapped to host time (one ClockOffset
    per camera, latched where the camera can latch its clock) and paired within ``slop_s``;
    unmatched frames are dropped and counted.
    Cameras in software trigger mode are triggered together at ``trigger_rate_hz``. With
    ``require_both`` false, the remaining camera's frames are delivered alone while the
    other one is lost. With ``exposure_leader`` set, the other camera takes the leader's
    exposure and gain (its auto loops' choice) every ``follow_period_s``, so both views keep
    comparable brightness.
    """

    def __init__(self, device_ids: dict, settings: dict, slop_s: float, require_both: bool,
                 trigger_rate_hz: float, queue_size: int = 4, exposure_leader: str = "",
                 follow_period_s: float = 0.5):
        self.require_both = require_both
        self.leader, self.follow_period_s = exposure_leader, follow_period_s
        self._wanted = dict(settings)  # as configured; a follower's exposure and gain are overridden
        self.follow_error = ""
        self.names = tuple(device_ids)
        # Cameras on PTP share one clock: one offset keeps the true difference of their stamps
        # (separate offsets would each absorb that camera's own minimum transfer delay).
        shared = ClockOffset() if all(settings[cam].ptp for cam in self.names) else None
        self.offsets = {cam: shared or ClockOffset() for cam in self.names}
        self.matcher = PairMatcher(self.names, int(slop_s * 1e9))
        self.singles = 0
        self.overflow = 0  # pairs dropped because the consumer did not take them in time
        self._lock = threading.Lock()
        self._ready = queue.Queue(maxsize=queue_size)
        self.cameras = {}
        try:
            for cam, device_id in device_ids.items():
                self.cameras[cam] = StreamingCamera(device_id, settings[cam], partial(self._on_frame, cam),
                                                    on_latch=partial(self._on_latch, cam))
        except SourceError as err:
            self.close()
            raise SourceError(f"{cam}.source: {err}") from None
        self._trigger_period = 1.0 / trigger_rate_hz
        self._stop = threading.Event()
        self._trigger_thread = threading.Thread(target=self._trigger_loop, name="software trigger", daemon=True)
        self._trigger_thread.start()
        if self.leader:
            threading.Thread(target=self._follow_loop, name="exposure follower", daemon=True).start()

    def sizes(self) -> dict:
        """Frame size (width, height) each camera is configured to deliver."""
        sizes = {}
        for cam, camera in self.cameras.items():
            got = camera.camera.readback()
            sizes[cam] = (got["width"], got["height"])
        return sizes

    def set_trigger_rate(self, rate_hz: float) -> None:
        """Trigger the cameras together at ``rate_hz`` from now on."""
        self._trigger_period = 1.0 / rate_hz

    def check(self, cam: str, settings: CameraSettings) -> str | None:
        """Return why camera ``cam`` cannot take ``settings``, or None."""
        return self.cameras[cam].check(settings)

    def update(self, cam: str, settings: CameraSettings) -> None:
        """Ask camera ``cam`` for ``settings``; a follower keeps its exposure and gain from the leader."""
        self._wanted[cam] = settings
        if not self.leader or cam == self.leader:
            self.cameras[cam].update(settings)

    def _follow_loop(self):
        follower = next(cam for cam in self.names if cam != self.leader)
        while not self._stop.wait(self.follow_period_s):
            current = self.cameras[self.leader].exposure_gain()
            if current is None:
                continue
            settings = dataclasses.replace(self._wanted[follower], exposure_auto=False, exposure_us=current[0],
                                           gain_auto=False, gain_db=current[1])
            self.follow_error = self.cameras[follower].check(settings) or ""
            if not self.follow_error:
                self.cameras[follower].update(settings)

    def _trigger_loop(self):
        # Both cameras are triggered back to back from one thread, so they expose together;
        # the schedule is absolute, so the rate does not drift by the time triggering takes.
        due = time.monotonic()
        while True:
            due = max(due + self._trigger_period, time.monotonic() - self._trigger_period)
            if self._stop.wait(max(0.0, due - time.monotonic())):
                return
            for camera in self.cameras.values():
                if camera.settings.trigger == "software":
                    camera.trigger()

    def _on_latch(self, cam: str, device_ns: int, host_before_ns: int, host_after_ns: int) -> None:
        with self._lock:
            self.offsets[cam].latch(device_ns, host_before_ns, host_after_ns)

    def _on_frame(self, cam: str, frame) -> None:
        other = self.names[1] if cam == self.names[0] else self.names[0]
        with self._lock:  # both camera threads come here, and PTP cameras share one offset
            stamp = self.offsets[cam].update(frame.device_ns, frame.host_ns)
            if not self.require_both and self.cameras[other].state != "streaming":
                self.matcher.flush(cam)
                self.singles += 1
                self._deliver(StampedPair(stamp, {cam: (frame.pixels, frame.encoding)}))
                return
            pair = self.matcher.add(cam, stamp, frame)
        if pair is not None:
            stamp, frames = pair
            self._deliver(StampedPair(stamp, {c: (frames[c].pixels, frames[c].encoding) for c in self.names}))

    def _deliver(self, pair: StampedPair) -> None:
        while True:
            try:
                self._ready.put_nowait(pair)
                return
            except queue.Full:
                try:
                    self._ready.get_nowait()
                    self.overflow += 1
                except queue.Empty:
                    pass

    def next_pair(self, timeout_s: float) -> StampedPair | None:
        """Return the next pair, or None after ``timeout_s``."""
        try:
            return self._ready.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def close(self):
        """Stop the pairing thread and close both cameras."""
        if hasattr(self, "_stop"):
            self._stop.set()
        for camera in self.cameras.values():
            camera.close()
