"""Sources of frame pairs for the capture node: two cameras, or the rig simulator.

``read_pair()`` returns ``(frames, truth)``: RGB frames per camera name and, for the
simulator, the rendered SimFrame (ground truth) - None for real cameras.
"""
import numpy as np

from bifocal_reid_ros.capture.sources import EndOfStream, SourceError, open_source
from bifocal_reid_ros.sim.render import renderer_for
from bifocal_reid_ros.sim.scenario import ScenarioError, load_scenario, with_dataset


class CameraPair:
    def __init__(self, specs: dict, kinds: dict, loop: bool):
        self.sources = {}
        for cam, spec in specs.items():
            try:
                self.sources[cam] = open_source(spec, kinds[cam], loop)
            except SourceError as err:
                self.close()
                raise SourceError(f"{cam}.source: {err}") from None

    def read_pair(self):
        return {cam: source.read() for cam, source in self.sources.items()}, None

    def close(self):
        for source in self.sources.values():
            source.close()


def simulated_scenario(scenario_path, dataset=None):
    """The scenario as camera_node renders it: with ``dataset``, its procedural people wear
    distinct data-set identities (camera-02 images), chosen by the scenario seed."""
    scenario = load_scenario(scenario_path, dataset or None)
    return with_dataset(scenario, dataset) if dataset else scenario


class SimulatedPair:
    """Renders a scenario frame by frame (scenario time advances 1/scenario.rate_hz per pair)."""

    def __init__(self, scenario_path: str, dataset: str | None, loop: bool):
        try:
            self.scenario = simulated_scenario(scenario_path, dataset)
        except (ScenarioError, OSError) as err:
            raise SourceError(f"sim.scenario: {err}") from None
        self.renderer = renderer_for(self.scenario.rig)
        self.times = self.scenario.times()
        self.loop, self._index = loop, 0
        self._rng = np.random.default_rng(self.scenario.seed)

    @property
    def rig(self):
        return self.scenario.rig

    def read_pair(self):
        if self._index >= len(self.times):
            if not self.loop or not len(self.times):
                raise EndOfStream(str(self.scenario.path))
            self._index = 0
        t = float(self.times[self._index])
        self._index += 1
        frame = self.renderer.render(self.scenario.state_at(t), self.scenario.lux, self._rng)
        return {"fisheye": frame.fisheye, "rectilinear": frame.rectilinear}, frame

    def close(self):
        pass
