"""The whole graph over DDS with the image detector (config/graph.yaml's default backend), end to end.

The walk bag of test_graph_replay (half scale: an enrolled owner walks in from 11 m to 1.4 m,
an unenrolled stranger at 4-8 m) is played through every node of config/graph.yaml with
detector_node's default backend, so the boxes come from the images and not from the
simulator. The bag is played at a quarter of its speed: on a loaded machine the detector then
still sees most frames (it works on the newest set and drops the stale ones), and images wait
for their late detections within reid_node's pairing window. The run is the session fixture
``image_detector_walks``, which test_container compares with the composed graph. The bag's true
boxes (read from the bag file, never played) only tell the test which track is whom.
"""
from collections import Counter

import pytest

from bifocal_reid_ros.bench.graph import default_detector
from bifocal_reid_ros.graph import GROUNDTRUTH_ABLATION
from test_graph_replay import OWNER, STRANGER, owner_and_stranger_decisions


@pytest.fixture
def replay(image_detector_walks):
    return image_detector_walks["processes"]


def test_the_default_detector_is_an_image_detector():
    assert default_detector() != GROUNDTRUTH_ABLATION


def test_the_detector_finds_both_people_in_the_images(replay):
    people = replay.track_people("walk")
    found = Counter(person for tracks in people.values() for person in tracks.values())
    print(f"tracked boxes per true person (None: no true box overlaps): {dict(found)}")
    assert found[OWNER] >= 10 and found[STRANGER] >= 10, found


def test_the_owner_is_identified_from_detected_boxes(replay):
    owner, stranger = owner_and_stranger_decisions(replay)
    print(f"owner decided as {dict(owner)}, stranger as {dict(stranger)}")
    # Floors well below what a quiet machine gives: the test must not pass on nothing decided.
    assert owner[OWNER] >= 8, owner
    assert owner[OWNER] >= 0.4 * sum(owner.values()), owner
    assert sum(stranger.values()) >= 5, stranger
    assert stranger[OWNER] == 0, f"stranger decided as {dict(stranger)}"
