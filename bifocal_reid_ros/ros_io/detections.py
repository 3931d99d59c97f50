"""PersonDetectionArray / IdentityArray <-> plain tuples."""
import math

from bifocal_reid_msgs.msg import Identity, IdentityArray, PersonDetection, PersonDetectionArray
from geometry_msgs.msg import Point
from sensor_msgs.msg import RegionOfInterest


def detection_array(header, detections) -> PersonDetectionArray:
    """Build a detection array; ``detections``: iterable of (track_id, (x, y, w, h), score)."""
    msg = PersonDetectionArray(header=header)
    for track_id, (x, y, w, h), score in detections:
        roi = RegionOfInterest(x_offset=int(x), y_offset=int(y), width=int(w), height=int(h))
        msg.detections.append(PersonDetection(track_id=int(track_id), roi=roi, score=float(score)))
    return msg


def detections_from_array(msg: PersonDetectionArray) -> list[tuple[int, tuple[int, int, int, int], float]]:
    """Return the detections of a message as (track_id, (x, y, w, h), score)."""
    return [(d.track_id, (d.roi.x_offset, d.roi.y_offset, d.roi.width, d.roi.height), d.score)
            for d in msg.detections]


def point(xyz) -> Point:
    """Return a Point of ``xyz``; None gives NaN coordinates."""
    x, y, z = (float(v) for v in xyz) if xyz is not None else (math.nan,) * 3
    return Point(x=x, y=y, z=z)


def ground_truth_identities(header, people) -> IdentityArray:
    """Return the true identities of simulated people (track id = person label, position = foot point)."""
    msg = IdentityArray(header=header)
    for person in people:
        msg.identities.append(Identity(track_id=int(person.label), person_id=person.id, confidence=1.0,
                                       height=float(person.height_m), height_sigma=0.0,
                                       position=point(person.foot)))
    return msg
