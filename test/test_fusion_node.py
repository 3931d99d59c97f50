"""fusion_node over DDS: published ReIdResultArrays, heights and /tf_static in; identities, markers
and the owner's pose out (base frame), with the expected values worked out by hand from the fusion
rules and the rig's geometry (level at 1.2 m: rectilinear optical (x, y, z) is base (z, -x, 1.2 - y))."""
import math

import pytest
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from bifocal_reid_msgs.msg import GalleryMatch, IdentityArray, PersonHeight, PersonHeightArray, ReIdResult, \
    ReIdResultArray
from bifocal_reid_ros.rectify.dewarp import DEFAULT_HFOV_DEG, dewarped_camera
from bifocal_reid_ros.reid.gallery import Gallery
from bifocal_reid_ros.ros_io.camera_info import camera_info_from_model
from bifocal_reid_ros.ros_io.detections import point
from bifocal_reid_ros.rig.frames import rig_links
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from bifocal_reid_ros.ros_io.tf import TF_STATIC_PUBLISHER, TFMessage, tf_message
from rigs import rig_for_size, write_rig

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


FOOT_IN_BASE = (4.0, -0.1, 0.0)
FOOT_COVARIANCE = (0.01, 0.0, 0.0, 0.0, 0.0004, 0.0, 0.0, 0.0, 0.09)  # rectilinear frame: x, y, depth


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
                                                                  foot=point(FOOT), distance=4.0,
                                                                  foot_covariance=FOOT_COVARIANCE)])


def publish_tf(ros):
    """The rig's tree on /tf_static (transient local: fusion_node gets it whenever it starts)."""
    pub = ros.node.create_publisher(TFMessage, "/tf_static", TF_STATIC_PUBLISHER)
    pub.publish(tf_message(rig_links(rig_for_size(W, H), "base_link"), ros.node.get_clock().now().to_msg()))
    return pub


def view_info(topic, width, height):
    """The CameraInfo fusion_node takes a view's camera from: the dewarped pinhole, the rectilinear."""
    rig = rig_for_size(W, H)
    if topic == "fisheye/dewarped/camera_info":
        return camera_info_from_model(dewarped_camera(rig.fisheye, width, height, hfov_deg=DEFAULT_HFOV_DEG))
    info = camera_info_from_model(rig.rectilinear)
    info.width, info.height, info.header.frame_id = width, height, rig.rectilinear.frame_id
    return info


def start_fusion(ros, tmp_path, gallery=None, view_infos=None, params=None, tf=True):
    """fusion_node reading the heights of a gallery file (written here unless given) with
    ``params``, publishers of its inputs (and /tf_static), and the views' CameraInfos
    (``view_infos``: topic -> (width, height), changeable) published at 10 Hz."""
    gallery = gallery or write_gallery(tmp_path / "gallery.db")
    node = ros.start("fusion_node", params_file=write_rig(tmp_path / "rig.yaml", W, H),
                     params={"gallery": str(gallery), "owner_id": "bob", "person_radius_m": 0.0,
                             # Both views are published for every stamp: never decide one alone
                             # (at start the first fisheye array would be, on the near path).
                             "view_max_age_s": 30.0, **(params or {})})
    pubs = {"/tf_static": publish_tf(ros)} if tf else {}
    pubs |= {topic: ros.node.create_publisher(kind, topic, PUBLISHER) for topic, kind in
             (("fisheye/reid", ReIdResultArray), ("rectilinear/reid", ReIdResultArray),
              ("persons/heights", PersonHeightArray))}
    sizes = dict(VIEW_INFOS) if view_infos is None else view_infos
    info_pubs = {topic: ros.node.create_publisher(CameraInfo, topic, PUBLISHER) for topic in VIEW_INFOS}

    def publish_infos():
        for topic, (width, height) in list(sizes.items()):
            info_pubs[topic].publish(view_info(topic, width, height))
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

    def fused():  # (stamp, identity) decided with the track's height (the first arrays may come before it)
        return [(m.header.stamp.sec, i) for m in identities.messages for i in m.identities
                if i.path == "overlap" and i.height > 0]

    def of_fused(collector):  # the owner poses / markers of those decisions
        stamps = {sec for sec, _ in fused()}
        return [m for m in collector.messages
                if (m.header if hasattr(m, "header") else m.markers[0].header).stamp.sec in stamps]

    assert play_until(ros, node, pubs, lambda: of_fused(owner) and of_fused(markers), frame), node.output()
    identity = fused()[-1][1]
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
    assert (identity.position.x, identity.position.y, identity.position.z) == pytest.approx(FOOT_IN_BASE)
    pose = of_fused(owner)[-1]
    assert pose.header.frame_id == "base_link" and pose.header.stamp.sec >= 1
    assert (pose.pose.position.x, pose.pose.position.y, pose.pose.position.z) == pytest.approx(FOOT_IN_BASE)
    # Standing still: facing the rig (base origin below it), yaw atan2(0.1, -4.0) about z.
    yaw = math.atan2(0.1, -4.0)
    q = pose.pose.orientation
    assert (q.x, q.y, q.z, q.w) == pytest.approx((0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))
    kinds = {m.type: m for m in of_fused(markers)[-1].markers}
    cylinder = kinds[Marker.CYLINDER]
    assert cylinder.header.frame_id == "base_link"
    # Upright in the base frame, as tall as the track's height, standing on the foot point.
    assert cylinder.scale.z == pytest.approx(1.81)
    p = cylinder.pose.position
    assert (p.x, p.y, p.z) == pytest.approx((4.0, -0.1, 1.81 / 2))
    assert cylinder.pose.orientation.w == pytest.approx(1.0)
    assert "bob" in kinds[Marker.TEXT_VIEW_FACING].text


def test_owner_pose_with_covariance_is_rotated_into_the_base_frame(ros, fusion):
    node, pubs = fusion
    owner = ros.collect(PoseWithCovarianceStamped, "owner/pose_with_covariance")
    # The first arrays may be decided before the first heights arrive (no stereo yet): a few frames on.
    assert play_until(ros, node, pubs, lambda: len(owner) >= 3, lambda sec: {
        "persons/heights": heights_array(sec, 1.81, 0.02),
        "fisheye/reid": reid_array("fisheye", sec, FISHEYE, (50, 20, 40, 100)),
        "rectilinear/reid": reid_array("rectilinear", sec, RECTILINEAR, (100, 50, 30, 100))}), node.output()
    msg = owner.messages[-1]
    assert msg.header.frame_id == "base_link"
    p = msg.pose.pose.position
    assert (p.x, p.y, p.z) == pytest.approx(FOOT_IN_BASE)
    cov = list(msg.pose.covariance)
    # Rectilinear x (0.01), y (0.0004), depth (0.09) are base -y, -z, x: base diagonal (0.09, 0.01, 0.0004).
    assert [cov[0], cov[7], cov[14]] == pytest.approx([0.09, 0.01, 0.0004])
    assert [cov[1], cov[2], cov[8]] == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    assert cov[35] == pytest.approx(math.pi ** 2)  # standing: the yaw is a guess


def test_outputs_keep_the_base_frame_on_every_path_and_near_uses_the_fisheye_foot_point(ros, tmp_path):
    node, pubs = start_fusion(ros, tmp_path, tf=False)
    identities = ros.collect(IdentityArray, "persons/identities")
    markers = ros.collect(MarkerArray, "persons/markers")
    owner = ros.collect(PoseStamped, "owner/pose")
    out = node.output

    def overlap(sec):
        return {"persons/heights": heights_array(sec, 1.81, 0.02),
                "fisheye/reid": reid_array("fisheye", sec, FISHEYE, (50, 20, 40, 100)),
                "rectilinear/reid": reid_array("rectilinear", sec, RECTILINEAR, (100, 50, 30, 100))}

    # No transforms yet: identities (base frame) without positions, no markers, no pose, and why.
    assert play_until(ros, node, pubs, lambda: len(identities) >= 3, overlap), out()
    assert all(math.isnan(i.position.x) for m in identities.messages for i in m.identities)
    assert ros.wait_for(lambda: "no transform into 'base_link'" in out(), 10), out()
    assert len(markers) == 0 and len(owner) == 0
    pubs["/tf_static"] = publish_tf(ros)
    assert play_until(ros, node, pubs, lambda: len(owner), lambda sec: overlap(100 + sec)), out()

    # Near path (rectilinear box cut), heights still fresh: the position is the fisheye foot point
    # on the ground, not the last stereo one. Box bottom edge v = 119.5 in the 200 x 150 view
    # (f = 100 / tan 60 deg, cy = 74.5): tan(down) = 45 / f, ground 1.2 / tan(down) ahead; column
    # u = 69.5 (cx = 99.5) is 30 / f * depth left of the fisheye axis, the fisheye 0.21 m right of the rig.
    f = 100 / math.tan(math.radians(60))
    depth = 1.2 / (45 / f)
    near_foot = (depth, 30 / f * depth - 0.21, 0.0)

    def near():  # once the new stamps' heights have arrived, the track's height rejects alice
        return [i for m in identities.messages if m.header.stamp.sec > 200 for i in m.identities
                if i.path == "near" and i.person_id]

    assert play_until(ros, node, pubs, near, lambda sec: {
        "persons/heights": heights_array(200 + sec, 1.81, 0.02),
        "fisheye/reid": reid_array("fisheye", 200 + sec, FISHEYE, (50, 20, 40, 100)),
        "rectilinear/reid": reid_array("rectilinear", 200 + sec, RECTILINEAR, (100, 0, 30, 200))}), out()
    got = near()[-1]
    assert got.person_id == "bob"
    assert (got.position.x, got.position.y, got.position.z) == pytest.approx(near_foot, abs=1e-6)
    assert ros.wait_for(lambda: owner.messages[-1].pose.position.x == pytest.approx(depth), 5), out()

    # Long path: stereo again (once the new stamps' heights have arrived).
    def long_with_height():
        return [i for i in identities.messages[-1].identities if i.path == "long" and math.isfinite(i.height)]

    assert play_until(ros, node, pubs, long_with_height,
                      lambda sec: {"persons/heights": heights_array(300 + sec, 1.81, 0.02),
                                   "fisheye/reid": reid_array("fisheye", 300 + sec, FISHEYE, (50, 20, 20, 40)),
                                   "rectilinear/reid": reid_array("rectilinear", 300 + sec, RECTILINEAR,
                                                                  (100, 50, 30, 100))}), out()
    long = long_with_height()[-1]
    assert (long.position.x, long.position.y, long.position.z) == pytest.approx(FOOT_IN_BASE)
    # One frame for the whole stream, whichever view triggered the output.
    frames = {m.header.frame_id for m in identities.messages} | {m.header.frame_id for m in owner.messages} | \
        {k.header.frame_id for m in markers.messages for k in m.markers}
    assert frames == {"base_link"}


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


def test_a_frame_whose_fisheye_array_never_comes_is_decided_on_the_rectilinear_alone(ros, fusion):
    """Both views are alive (never silent for view_max_age_s), but the fisheye re-id skips some
    frames (its reid_node found no detections to pair, say): those frames are decided on the
    rectilinear array once a later pair completes, each once and in stamp order."""
    node, pubs = fusion
    identities = ros.collect(IdentityArray, "persons/identities")
    for sec in range(181, 201):  # until both views flow (stamps within view_max_age_s of what follows)
        pubs["fisheye/reid"].publish(reid_array("fisheye", sec, FISHEYE, (50, 20, 40, 100)))
        pubs["rectilinear/reid"].publish(reid_array("rectilinear", sec, RECTILINEAR, (100, 50, 30, 100)))
        if ros.wait_for(lambda: len(identities) >= 2, 0.5, process=node):
            break
    assert len(identities) >= 2, node.output()
    identities.messages.clear()
    skipped = {203, 205, 206, 209}
    for sec in range(201, 212):
        pubs["rectilinear/reid"].publish(reid_array("rectilinear", sec, RECTILINEAR, (100, 50, 30, 100)))
        if sec not in skipped:
            pubs["fisheye/reid"].publish(reid_array("fisheye", sec, FISHEYE, (50, 20, 40, 100)))
        ros.wait_for(lambda: False, 0.05)
    assert ros.wait_for(lambda: any(m.header.stamp.sec == 211 for m in identities.messages), 10), node.output()
    stamps = [m.header.stamp.sec for m in identities.messages if m.header.stamp.sec > 200]
    assert stamps == sorted(set(stamps))  # each frame once, in order
    # Best effort may lose a message on a loaded machine; most skipped frames are decided.
    assert len(skipped & set(stamps)) >= 3, stamps
