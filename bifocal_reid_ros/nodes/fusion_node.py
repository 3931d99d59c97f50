"""fusion_node: identity per track from both views' re-id and the stereo height.

Subscribes ``fisheye/reid``, ``rectilinear/reid`` (ReIdResultArray) and ``persons/heights``;
the two views' arrays of one stamp (paired by identical stamps, or around the rectilinear array
within the tolerance with ``approximate_sync``; a view silent for
``view_max_age_s`` is not waited for) decide every track they contain, with the track's
latest height (if not older than ``height_max_age_s``): one decision per track and frame.
Publishes ``persons/identities`` (IdentityArray, header of the triggering re-id array),
``persons/markers`` (a cylinder foot -> head and a text per identified person with a
height, rectilinear optical frame) and ``owner/pose`` (foot point of ``owner_id`` when it is
identified and its position is known). Path rule, fusion and rejection: perception/fusion.py.
"""
import math

import numpy as np
from geometry_msgs.msg import Pose, PoseStamped
from rclpy.duration import Duration
from rclpy.node import Node
from visualization_msgs.msg import Marker, MarkerArray

from bifocal_reid_msgs.msg import GalleryMatch, Identity, IdentityArray, PersonDetection, PersonHeightArray, \
    ReIdResultArray
from bifocal_reid_ros.perception.fusion import FusionSettings, ViewObservation, cylinder_pose, decide, \
    load_gallery_heights
from bifocal_reid_ros.perception.height import TrackHeight
from bifocal_reid_ros.ros_io.detections import point
from bifocal_reid_ros.ros_io.dewarp_parameters import DEWARP_PARAMS
from bifocal_reid_ros.ros_io.diagnostics import DIAGNOSTICS_PARAMS, OK, WARN, InputMonitor, sync_params
from bifocal_reid_ros.ros_io.parameters import Param, ParameterSchema
from bifocal_reid_ros.ros_io.qos import PUBLISHER, SENSOR_SUBSCRIBER
from bifocal_reid_ros.ros_io.rig_parameters import incomplete_rig, rig_error, rig_from_values, rig_params
from bifocal_reid_ros.ros_io.rejections import RejectionLog
from bifocal_reid_ros.ros_io.spin import main_for
from bifocal_reid_ros.ros_io.sync import stamp_key

VIEWS = ("fisheye", "rectilinear")


def _gallery_file_error(path: str):
    if not path:
        return None
    try:
        load_gallery_heights(path)
    except ValueError as err:
        return str(err)
    return None


PARAMS = [
    Param("owner_id", "", "gallery person id whose pose is published on owner/pose ('' = none)"),
    Param("gallery_heights_file", "", "YAML mapping person_id: height [m] for the height rejection "
          "('' = no known heights: nobody is rejected)", check=_gallery_file_error),
    Param("view_max_age_s", 1.0, "a view whose last re-id array is older than this (in stamps) is silent: "
          "the other view's arrays are then decided alone instead of waiting for the pair [s]",
          min=0.0, max=60.0),
    Param("height_max_age_s", 2.0, "a track's height is used if not older than this [s]", min=0.0, max=3600.0),
    *DEWARP_PARAMS,
    Param("gallery_height_px", 128.0, "person height of the gallery images [px]", min=1.0, max=4096.0),
    Param("min_height_fraction", 0.5, "a view is usable when the probe is at least this fraction of the "
          "gallery height tall", min=0.0, max=10.0),
    Param("border_px", 1, "a box this close to a view's edge is cut: the person is not whole there",
          min=0, max=1000),
    Param("unknown_distance", 0.8, "unknown when the best fused score (distance / median distance) is above",
          min=0.0, max=100.0),
    Param("min_confidence", 0.05, "unknown when the confidence (s2 - s1) / s2 is below", min=0.0, max=1.0),
    Param("marker_lifetime_s", 1.0, "lifetime of the markers [s]", min=0.0, max=3600.0),
    *sync_params(), *DIAGNOSTICS_PARAMS,
    *rig_params(),
]


def _seconds(header) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


class FusionNode(Node):
    def __init__(self):
        super().__init__("fusion_node")
        self.schema = ParameterSchema(PARAMS, cross_check=rig_error, overrides_check=incomplete_rig)
        self._build(self.schema.declare(self))
        self._reject = RejectionLog(self)
        self.inputs = InputMonitor(self._reject, self.schema)
        self.sync = self.inputs.pairing(VIEWS, primary="rectilinear",
                                        on_reject=lambda view, why: self._reject(f"{view}/reid", why))
        self.last_stamp = {view: -math.inf for view in VIEWS}
        self.heights = {}                             # track id -> TrackHeight
        self.identities_pub = self.create_publisher(IdentityArray, "persons/identities", PUBLISHER)
        self.markers_pub = self.create_publisher(MarkerArray, "persons/markers", PUBLISHER)
        self.owner_pub = self.create_publisher(PoseStamped, "owner/pose", PUBLISHER)
        for view in VIEWS:
            # One view alone is decided alone (view_max_age_s): a silent view degrades, never stops the node.
            self.inputs.subscribe(ReIdResultArray, f"{view}/reid", lambda m, v=view: self._on_reid(v, m),
                                  SENSOR_SUBSCRIBER, needed=WARN)
        # Heights come only for people in the stereo overlap.
        self.inputs.subscribe(PersonHeightArray, "persons/heights", self._on_heights, SENSOR_SUBSCRIBER, needed=OK)
        self.add_post_set_parameters_callback(lambda _: self._build(self.schema.values))

    def _build(self, values):
        rect = rig_from_values(values).rectilinear
        self.settings = FusionSettings((values["dewarp.width"], values["dewarp.height"]), (rect.width, rect.height),
                                       values["gallery_height_px"], values["min_height_fraction"],
                                       values["border_px"], values["unknown_distance"], values["min_confidence"])
        path = values["gallery_heights_file"]
        self.gallery_heights = load_gallery_heights(path) if path else {}

    def _on_heights(self, msg: PersonHeightArray):
        stamp = _seconds(msg.header)
        for h in msg.heights:
            previous = self.heights.get(h.track_id)
            if previous is not None and stamp < previous.stamp:
                self._reject("persons/heights", f"track {h.track_id}: stamp {stamp:.9f} s is older than the last")
                continue
            head, foot = (np.array([p.x, p.y, p.z]) for p in (h.head, h.foot))
            self.heights[h.track_id] = TrackHeight(h.track_id, h.height, h.sigma, h.num_measurements, head, foot,
                                                   h.distance, stamp)

    def _on_reid(self, view: str, msg: ReIdResultArray):
        stamp = _seconds(msg.header)
        if msg.view and msg.view != view:
            return self._reject(f"{view}/reid", f"view is '{msg.view}', expected '{view}'")
        if stamp < self.last_stamp[view]:
            return self._reject(f"{view}/reid", f"stamp {stamp:.9f} s is older than the last {self.last_stamp[view]:.9f} s")
        self.last_stamp[view] = stamp
        other = VIEWS[1 - VIEWS.index(view)]
        pair = self.sync.add(view, stamp_key(msg.header), msg)
        if pair is not None:
            self._decide(pair, pair["rectilinear"].header)  # a pair's stamp: the rectilinear one
        elif self.last_stamp[other] < stamp - self.schema.values["view_max_age_s"]:
            self._decide({view: msg}, msg.header)  # the other view is silent: this one alone

    def _decide(self, arrays: dict, header):
        """Identities of every track in the re-id arrays of one stamp (one or both views)."""
        v = self.schema.values
        self.heights = {t: h for t, h in self.heights.items() if _seconds(header) - h.stamp <= v["height_max_age_s"]}
        seen = {view: {} for view in VIEWS}
        for view, msg in arrays.items():
            for result in msg.results:
                if result.track_id == PersonDetection.TRACK_NONE:
                    self._reject(f"{view}/reid", "result without track id")
                    continue
                r = result.roi
                seen[view][result.track_id] = ViewObservation(
                    (r.x_offset, r.y_offset, r.width, r.height), result.probe_height_px,
                    tuple((m.person_id, m.distance) for m in result.ranking))
        out = IdentityArray(header=header)
        markers = MarkerArray()
        for track_id in sorted(set(seen["fisheye"]) | set(seen["rectilinear"])):
            try:
                d = decide(track_id, seen["fisheye"].get(track_id), seen["rectilinear"].get(track_id),
                           self.heights.get(track_id), self.gallery_heights, self.settings)
            except ValueError as err:
                self._reject(f"track {track_id}", str(err))
                continue
            out.identities.append(self._identity(d))
            if d.person_id and d.height is not None:
                markers.markers.extend(self._markers(header, d))
            if d.person_id and d.person_id == v["owner_id"] and d.height is not None:
                self.owner_pub.publish(PoseStamped(header=header, pose=_pose_at(d.height.foot)))
        self.identities_pub.publish(out)
        if markers.markers:
            self.markers_pub.publish(markers)

    @staticmethod
    def _identity(d) -> Identity:
        h = d.height
        return Identity(track_id=d.track_id, path=d.path, person_id=d.person_id, confidence=float(d.confidence),
                        ranking=[GalleryMatch(person_id=p, distance=float(s)) for p, s in d.ranking],
                        num_rejected_by_height=len(d.rejected),
                        height=math.nan if h is None else float(h.height),
                        height_sigma=math.nan if h is None else float(h.sigma),
                        position=point(None if h is None else h.foot))

    def _markers(self, header, d) -> list:
        centre, q, length = cylinder_pose(d.height.head, d.height.foot)
        lifetime = Duration(seconds=self.schema.values["marker_lifetime_s"]).to_msg()
        body = Marker(header=header, ns="identities", id=2 * d.track_id, type=Marker.CYLINDER,
                      action=Marker.ADD, lifetime=lifetime)
        body.pose = _pose_at(centre, q)
        body.scale.x = body.scale.y = 0.5
        body.scale.z = length
        body.color.r, body.color.g, body.color.b, body.color.a = 0.2, 0.6, 1.0, 0.5
        text = Marker(header=header, ns="identities", id=2 * d.track_id + 1, type=Marker.TEXT_VIEW_FACING,
                      action=Marker.ADD, lifetime=lifetime,
                      text=f"{d.person_id} {d.confidence:.2f} ({d.height.height:.2f} m)")
        text.pose = _pose_at(d.height.head)
        text.scale.z = 0.25
        text.color.r = text.color.g = text.color.b = text.color.a = 1.0
        return [body, text]


def _pose_at(position, quaternion=(0.0, 0.0, 0.0, 1.0)):
    pose = Pose()
    pose.position = point(position)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(c) for c in quaternion)
    return pose


main = main_for(FusionNode, "fusion_node")
