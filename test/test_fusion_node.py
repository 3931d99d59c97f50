"""fusion_node over DDS: published ReIdResultArrays and heights in; identities, markers and
the owner's pose out, with the expected values worked out by hand from the fusion rules."""
import math

import pytest
from geometry_msgs.msg import PoseStamped
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from bifocal_reid_msgs.msg import GalleryMatch, IdentityArray, PersonHeight, PersonHeightArray, ReIdResult, \
    ReIdResultArray
from bifocal_reid_ros.ros_io.detections import point
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from rigs import write_rig

W, H = 320, 240  # rectilinear image; dewarped fisheye 200 x 150
TRACK = 3
# Fisheye alone cannot tell alice from bob; the rectilinear view (another scale) prefers bob.
FISHEYE = [("alice", 1.0), ("bob", 1.02), ("carol", 3.0), ("dave", 3.5)]
RECTILINEAR = [("bob", 10.0), ("alice", 30.0), ("carol", 32.0), ("dave", 35.0)]
HEAD, FOOT = (0.1, -0.6, 4.0), (0.1, 1.2, 4.0)


def reid_array(view, sec, ranking, box, track=TRACK):
    header = Header(frame_id=f"{view}_optical_frame")
    header.stamp.sec = sec
    result = ReIdResult(track_id=track, probe_height_px=float(box[3]),
                        ranking=[GalleryMatch(person_id=p, distance=d) for p, d in ranking])
    result.roi.x_offset, result.roi.y_offset, result.roi.width, result.roi.height = box
    return ReIdResultArray(header=header, view=view, results=[result])


def heights_array(sec, height, sigma):
    header = Header(frame_id="rectilinear_optical_frame")
    header.stamp.sec = sec
    return PersonHeightArray(header=header, heights=[PersonHeight(track_id=TRACK, height=height, sigma=sigma,
                                                                  num_measurements=4, head=point(HEAD),
                                                                  foot=point(FOOT), distance=4.0)])


def start_fusion(ros, tmp_path, params=None):
    """fusion_node on a small rig with known gallery heights (and ``params``), and publishers of its inputs."""
    heights_file = tmp_path / "heights.yaml"
    heights_file.write_text("alice: 1.62\nbob: 1.80\ncarol: 1.79\n")
    node = ros.start("fusion_node", params_file=write_rig(tmp_path / "rig.yaml", W, H),
                     params={"gallery_heights_file": str(heights_file), "owner_id": "bob",
                             "dewarp.width": 200, "dewarp.height": 150, **(params or {})})
    pubs = {topic: ros.node.create_publisher(kind, topic, PUBLISHER) for topic, kind in
            (("fisheye/reid", ReIdResultArray), ("rectilinear/reid", ReIdResultArray),
             ("persons/heights", PersonHeightArray))}
    return node, pubs


@pytest.fixture
def fusion(ros, tmp_path):
    return start_fusion(ros, tmp_path)


def play_until(ros, node, pubs, done, frame, timeout=20):
    """Publish ``frame(sec)`` -> {topic: msg} with increasing stamps until ``done()``."""
    for sec in range(1, 10 * timeout):
        for topic, msg in frame(sec).items():
            pubs[topic].publish(msg)
        if ros.wait_for(done, 0.1, process=node):
            return True
    return False


def test_overlap_fuses_both_views_rejects_by_height_and_publishes_owner(ros, fusion):
    node, pubs = fusion
    identities = ros.collect(IdentityArray, "persons/identities")
    markers = ros.collect(MarkerArray, "persons/markers")
    owner = ros.collect(PoseStamped, "owner/pose")

    def frame(sec):
        return {"persons/heights": heights_array(sec, 1.81, 0.02),
                "fisheye/reid": reid_array("fisheye", sec, FISHEYE, (50, 20, 40, 100)),
                "rectilinear/reid": reid_array("rectilinear", sec, RECTILINEAR, (100, 50, 30, 100))}

    def fused():
        return [i for m in identities.messages for i in m.identities if i.path == "overlap"]

    assert play_until(ros, node, pubs, lambda: fused() and len(owner) and len(markers), frame), node.output()
    identity = fused()[-1]
    assert identity.track_id == TRACK and identity.person_id == "bob"
    # Eq. (5): [1.81 - 0.04, 1.81 + 0.04] rejects alice (1.62); carol (1.79) stays; dave has no height.
    assert identity.num_rejected_by_height == 1
    assert [m.person_id for m in identity.ranking] == ["bob", "carol", "dave"]
    bob = (1.02 / 2.01 + 10 / 31) / 2       # medians 2.01 and 31
    carol = (3.0 / 2.01 + 32 / 31) / 2
    assert identity.ranking[0].distance == pytest.approx(bob, rel=1e-6)
    assert identity.confidence == pytest.approx((carol - bob) / carol, rel=1e-6)
    assert identity.height == pytest.approx(1.81) and identity.height_sigma == pytest.approx(0.02)
    assert (identity.position.x, identity.position.y, identity.position.z) == pytest.approx(FOOT)
    pose = owner.messages[-1]
    assert (pose.pose.position.x, pose.pose.position.y, pose.pose.position.z) == pytest.approx(FOOT)
    assert pose.header.stamp.sec >= 1
    kinds = {m.type: m for m in markers.messages[-1].markers}
    cylinder = kinds[Marker.CYLINDER]
    assert cylinder.scale.z == pytest.approx(1.8)
    assert cylinder.pose.position.y == pytest.approx((HEAD[1] + FOOT[1]) / 2)
    # The cylinder's z axis is turned onto foot -> head = -y: a half-turn about x, quaternion (+-0.707, 0, 0, 0.707).
    assert abs(cylinder.pose.orientation.x) == pytest.approx(math.sqrt(0.5))
    assert "bob" in kinds[Marker.TEXT_VIEW_FACING].text


def test_single_view_paths_and_bad_input(ros, fusion):
    node, pubs = fusion
    identities = ros.collect(IdentityArray, "persons/identities")
    owner = ros.collect(PoseStamped, "owner/pose")
    out = node.output

    def by_path(path):
        return [i for m in identities.messages for i in m.identities if i.path == path]

    # Rectilinear box cut at its top edge: near path, fisheye only, ambiguous -> unknown.
    assert play_until(ros, node, pubs, lambda: by_path("near"), lambda sec: {
        "fisheye/reid": reid_array("fisheye", sec, FISHEYE, (50, 20, 40, 100)),
        "rectilinear/reid": reid_array("rectilinear", sec, RECTILINEAR, (100, 0, 30, 200))}), out()
    near = by_path("near")[-1]
    assert near.person_id == "" and math.isnan(near.height) and near.num_rejected_by_height == 0
    assert len(owner) == 0
    # A probe of 40 px in the fisheye view (< 64): long path, rectilinear alone picks bob.
    assert play_until(ros, node, pubs, lambda: by_path("long"), lambda sec: {
        "fisheye/reid": reid_array("fisheye", 100 + sec, FISHEYE, (50, 20, 20, 40)),
        "rectilinear/reid": reid_array("rectilinear", 100 + sec, RECTILINEAR, (100, 50, 30, 100))}), out()
    assert by_path("long")[-1].person_id == "bob"
    # Bad input: untracked result, NaN distances, wrong view name, old stamp.
    bad = reid_array("fisheye", 500, [("alice", math.nan)], (50, 20, 40, 100))
    pubs["fisheye/reid"].publish(reid_array("fisheye", 499, FISHEYE, (50, 20, 40, 100), track=-1))
    pubs["fisheye/reid"].publish(bad)
    pubs["rectilinear/reid"].publish(reid_array("fisheye", 500, RECTILINEAR, (100, 50, 30, 100)))
    pubs["fisheye/reid"].publish(reid_array("fisheye", 2, FISHEYE, (50, 20, 40, 100)))
    for reason in ("result without track id", "must be finite", "expected 'rectilinear'", "is older than the last"):
        assert ros.wait_for(lambda: reason in out(), 10), (reason, out())
    assert node.returncode is None
