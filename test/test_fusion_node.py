"""fusion_node over DDS: published ReIdResultArrays and heights in; identities, markers and
the owner's pose out, with the expected values worked out by hand from the fusion rules."""
import math

import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from bifocal_reid_msgs.msg import GalleryMatch, IdentityArray, PersonHeight, PersonHeightArray, ReIdResult, \
    ReIdResultArray
from bifocal_reid_ros.reid.gallery import Gallery
from bifocal_reid_ros.ros_io.detections import point
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from rigs import write_rig

W, H = 320, 240  # rectilinear image; dewarped fisheye 200 x 150
VIEW_INFOS = {"fisheye/dewarped/camera_info": (200, 150), "rectilinear/camera_info": (W, H)}
TRACK = 3
# Fisheye alone cannot tell alice from bob; the rectilinear view (another scale) prefers bob.
FISHEYE = [("alice", 1.0), ("bob", 1.02), ("carol", 3.0), ("dave", 3.5)]
RECTILINEAR = [("bob", 10.0), ("alice", 30.0), ("carol", 32.0), ("dave", 35.0)]
HEAD, FOOT = (0.1, -0.6, 4.0), (0.1, 1.2, 4.0)
# Heights in the reid nodes' gallery file (sigma 1 mm: the gate is the track's); dave has none.
GALLERY_HEIGHTS = {"alice": 1.62, "bob": 1.80, "carol": 1.79}


def write_gallery(path, heights=GALLERY_HEIGHTS):
    with Gallery.open(path, "some-model", 4) as gallery:
        for k, person in enumerate(["alice", "bob", "carol", "dave"]):
            gallery.enroll(person, [float(k == i) for i in range(4)],
                           height=(heights[person], 0.001) if person in heights else None)
    return path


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


def start_fusion(ros, tmp_path, gallery=None, view_infos=None, params=None):
    """fusion_node reading the heights of a gallery file (written here unless given) with
    ``params``, publishers of its inputs, and the views' CameraInfos (``view_infos``: topic ->
    (width, height), changeable) published at 10 Hz."""
    gallery = gallery or write_gallery(tmp_path / "gallery.db")
    node = ros.start("fusion_node", params_file=write_rig(tmp_path / "rig.yaml", W, H),
                     params={"gallery": str(gallery), "owner_id": "bob", **(params or {})})
    pubs = {topic: ros.node.create_publisher(kind, topic, PUBLISHER) for topic, kind in
            (("fisheye/reid", ReIdResultArray), ("rectilinear/reid", ReIdResultArray),
             ("persons/heights", PersonHeightArray))}
    sizes = dict(VIEW_INFOS) if view_infos is None else view_infos
    info_pubs = {topic: ros.node.create_publisher(CameraInfo, topic, PUBLISHER) for topic in VIEW_INFOS}

    def publish_infos():
        for topic, (width, height) in list(sizes.items()):
            info_pubs[topic].publish(CameraInfo(width=width, height=height))
    ros.node.create_timer(0.1, publish_infos)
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
    # The heights come from the gallery file alone: no other source of heights exists.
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


def test_heights_follow_the_gallery_file_and_a_missing_file_turns_the_gate_off(ros, tmp_path):
    path = tmp_path / "later.db"
    node, pubs = start_fusion(ros, tmp_path, gallery=path)
    identities = ros.collect(IdentityArray, "persons/identities")

    def frame(sec):
        return {"persons/heights": heights_array(sec, 1.81, 0.02),
                "fisheye/reid": reid_array("fisheye", sec, FISHEYE, (50, 20, 40, 100)),
                "rectilinear/reid": reid_array("rectilinear", sec, RECTILINEAR, (100, 50, 30, 100))}

    def latest_overlap(start):
        found = [i for m in identities.messages[start:] for i in m.identities if i.path == "overlap"]
        return found[-1] if found else None

    assert play_until(ros, node, pubs, lambda: latest_overlap(0), frame), node.output()
    assert "height rejection off until the gallery is readable" in node.output()
    assert latest_overlap(0).num_rejected_by_height == 0  # no file: nobody has a height
    write_gallery(path)
    n = len(identities)
    assert play_until(ros, node, pubs, lambda: latest_overlap(n) and latest_overlap(n).num_rejected_by_height == 1,
                      lambda sec: frame(100 + sec)), node.output()
    # carol's height changes in the file (another process): she is rejected too from then on.
    with Gallery.open(path, "some-model", 4) as gallery:
        gallery.forget("carol")
        gallery.enroll("carol", [0.0, 0.0, 1.0, 0.0], height=(1.60, 0.001))
    n = len(identities)
    assert play_until(ros, node, pubs, lambda: latest_overlap(n) and latest_overlap(n).num_rejected_by_height == 2,
                      lambda sec: frame(300 + sec)), node.output()
    assert [m.person_id for m in latest_overlap(n).ranking] == ["bob", "dave"]
    assert "4 persons with a known height" not in node.output() and "3 persons with a known height" in node.output()
    assert node.returncode is None


def test_a_gallery_path_is_required(ros, tmp_path):
    node = ros.start("fusion_node", params={"owner_id": "bob"})
    assert node.wait(30) != 0
    assert "gallery: a file path is required" in node.output()


def test_view_sizes_follow_the_camera_infos(ros, tmp_path):
    """No parameter: a view's size comes from its CameraInfo; until it arrives its arrays wait."""
    sizes = {"rectilinear/camera_info": (W, H)}
    node, pubs = start_fusion(ros, tmp_path, view_infos=sizes)
    identities = ros.collect(IdentityArray, "persons/identities")
    out = node.output

    def paths(start=0):
        return [i.path for m in identities.messages[start:] for i in m.identities]

    def frame(sec):
        return {"fisheye/reid": reid_array("fisheye", sec, FISHEYE, (50, 20, 40, 100)),
                "rectilinear/reid": reid_array("rectilinear", sec, RECTILINEAR, (100, 50, 30, 100))}
    assert play_until(ros, node, pubs, lambda: "no fisheye/dewarped/camera_info received yet" in out(), frame), out()
    sizes["fisheye/dewarped/camera_info"] = (200, 150)  # the 40x100 box at (50, 20) fits: overlap
    assert play_until(ros, node, pubs, lambda: "overlap" in paths(), frame), out()
    sizes["fisheye/dewarped/camera_info"] = (80, 100)   # now it is cut at the view's edges: long
    n = len(identities)
    assert play_until(ros, node, pubs, lambda: "long" in paths(n), frame), out()
    assert "fisheye/dewarped/camera_info: fisheye view 80x100" in out()
    sizes["fisheye/dewarped/camera_info"] = (200, 150)
    sizes["rectilinear/camera_info"] = (120, 120)       # the rectilinear box is cut instead: near
    n = len(identities)
    assert play_until(ros, node, pubs, lambda: "near" in paths(n), frame), out()
    assert node.returncode is None
