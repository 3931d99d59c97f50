"""reid_node end to end over DDS: gallery services, rankings, bad crops, live-track enrolment, durability."""
import math
import signal
import threading
import time

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from bifocal_reid_msgs.msg import PersonDetectionArray, PersonHeight, PersonHeightArray, ReIdResultArray
from bifocal_reid_msgs.srv import Enroll, Forget, ListGallery
from bifocal_reid_ros.reid.datasets import load_dataset
from bifocal_reid_ros.reid.features import extract, make_extractor
from bifocal_reid_ros.reid.gallery import Gallery
from bifocal_reid_ros.reid.matcher import Matcher
from bifocal_reid_ros.reid.model_file import ReidModel, load_model, save_model
from bifocal_reid_ros.reid.xqda import XqdaModel, euclidean_distance
from bifocal_reid_ros.ros_io.detections import detection_array
from bifocal_reid_ros.ros_io.image import array_to_image
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from ros_harness import GRAPH_REMAPS

W, H = 320, 240
# Two synthetic people: shirt and trouser colours differ in hue, so any colour feature separates them.
PEOPLE = {"alice": ((200, 40, 40), (40, 40, 160)), "bob": ((40, 170, 40), (220, 200, 40))}
PARAMS = {"view": "rectilinear", "feature": "lomo", "min_crop_height_px": 32, "max_enroll_images": 8}
REMAPS = GRAPH_REMAPS["reid_rectilinear"]  # the default graph's topics of the rectilinear view


def person(name, height, width, seed):
    """An RGB crop of ``name``: shirt over trousers with darker horizontal stripes and noise."""
    shirt, trousers = PEOPLE[name]
    image = np.empty((height, width, 3), np.int64)
    image[: height * 2 // 5], image[height * 2 // 5:] = shirt, trousers
    image[(np.arange(height) // 6) % 3 == 0] //= 2
    noise = np.random.default_rng(seed).integers(-25, 26, image.shape)
    return np.clip(image + noise, 0, 255).astype(np.uint8)


def scene(people, seed=0):
    """A grey noisy frame with people pasted at their boxes: [(name, (x, y, w, h))]."""
    image = np.random.default_rng(seed).integers(90, 140, (H, W, 3), dtype=np.uint8)
    for index, (name, (x, y, w, h)) in enumerate(people):
        image[y:y + h, x:x + w] = person(name, h, w, seed * 10 + index)
    return image


class Camera:
    """Plays camera + detector: an image and its detections with one stamp per frame."""

    def __init__(self, ros):
        self.ros = ros
        self.image_pub = ros.node.create_publisher(Image, "rectilinear/image_raw", PUBLISHER)
        self.detections_pub = ros.node.create_publisher(PersonDetectionArray, "rectilinear/detections", PUBLISHER)
        self.sec = 0
        self._lock = threading.Lock()

    def publish(self, image, detections, encoding="rgb8") -> int:
        with self._lock:
            self.sec += 1
            header = Header(frame_id="rectilinear_optical")
            header.stamp.sec = self.sec
            self.image_pub.publish(array_to_image(image, encoding, header))
            self.detections_pub.publish(detection_array(header, detections))
            return self.sec

    def publish_until(self, node, image, detections, done, timeout=20.0) -> bool:
        """Publish frames until ``done()`` (discovery takes a moment, best effort may drop)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.publish(image, detections)
            if self.ros.wait_for(done, 0.15, process=node):
                return True
        return False


class Periodic:
    """Calls ``fn()`` every ``period`` s in a thread."""

    def __init__(self, fn, period=0.1):
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(fn, period), daemon=True)

    def _run(self, fn, period):
        while not self._stop.wait(period):
            fn()

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def streaming(camera, image, detections, period=0.1) -> Periodic:
    """Publishes one frame every ``period`` s in a thread (a live camera for track enrolment)."""
    return Periodic(lambda: camera.publish(image, detections), period)


# Requests each service refuses without changing the gallery (an empty person id).
WARM_UP = {Enroll: {"person_id": ""}, Forget: {"person_id": ""}, ListGallery: {}}


class GalleryClient:
    def __init__(self, ros, node, node_name="reid_node"):
        self.ros, self.node = ros, node
        self.clients = {srv: ros.node.create_client(srv, f"{node_name}/gallery/{name}")
                        for srv, name in ((Enroll, "enroll"), (Forget, "forget"), (ListGallery, "list"))}
        self.warm = set()

    def call(self, srv, timeout=30.0, attempts=1, **fields):
        """Call and wait; ``attempts`` > 1 re-sends an idempotent request that got no reply (a
        request sent before the server's reader is matched is lost)."""
        client = self.clients[srv]
        assert client.wait_for_service(timeout_sec=20), self.node.output()
        if srv not in self.warm:
            self._warm_up(srv)
        for _ in range(attempts):
            future = client.call_async(srv.Request(**fields))
            if self.ros.wait_for(future.done, timeout / attempts, process=self.node):
                return future.result()
            client.remove_pending_request(future)
        raise AssertionError(f"no reply from gallery service {srv.__name__}:\n{self.node.output()}")

    def _warm_up(self, srv):
        """Make one round trip with a request the node refuses without a change.

        A reply sent before the server has matched the client's response reader is lost
        ("failed to send response"): a non-idempotent request must not be the first.
        """
        client = self.clients[srv]
        for _ in range(10):
            future = client.call_async(srv.Request(**WARM_UP[srv]))
            if self.ros.wait_for(future.done, 3.0, process=self.node):
                self.warm.add(srv)
                return
            client.remove_pending_request(future)
        raise AssertionError(f"no reply from gallery service {srv.__name__}:\n{self.node.output()}")

    def wait_for_frames(self, timeout=20.0):
        """Until the node has paired frames: an unknown track is then refused as such."""
        assert self.ros.wait_for(lambda: "unknown track id 99" in self.call(
            Enroll, person_id="nobody", track_id=99, num_samples=1, timeout_s=1.0).message, timeout), \
            self.node.output()

    def enroll_track_later(self, person_id, track_id, num_samples=8, timeout_s=30.0):
        """Send a live-track enrolment; the future of its reply."""
        return self.clients[Enroll].call_async(Enroll.Request(person_id=person_id, track_id=track_id,
                                                              num_samples=num_samples, timeout_s=timeout_s))

    def enroll_images(self, person_id, crops, encoding="rgb8"):
        return self.call(Enroll, person_id=person_id, images=[array_to_image(c, encoding) for c in crops])

    def listing(self):
        response = self.call(ListGallery, attempts=10)
        return dict(zip(response.person_ids, response.num_samples))


def start(ros, gallery_path, prefix=(), **params):
    node = ros.start("reid_node", params={**PARAMS, "gallery": str(gallery_path), **params}, remaps=REMAPS,
                     prefix=prefix)
    return node, GalleryClient(ros, node), Camera(ros)


def enrolment_crops(name, seeds):
    return [person(name, 128, 48, seed) for seed in seeds]


def test_enrolled_person_ranks_first_and_gallery_services(ros, tmp_path):
    node, gallery, camera = start(ros, tmp_path / "gallery.sqlite")
    crops = {name: enrolment_crops(name, (1, 2)) for name in PEOPLE}
    for name in PEOPLE:
        response = gallery.enroll_images(name, crops[name])
        assert response.success and response.num_samples == 2, response.message
    assert gallery.listing() == {"alice": 2, "bob": 2}

    # Probe: alice at another size and position, with other noise, than any enrolled crop.
    results = ros.collect(ReIdResultArray, "rectilinear/reid")
    box = (150, 40, 56, 170)
    image = scene([("alice", box)], seed=5)
    assert camera.publish_until(node, image, [(4, box, 0.9)], lambda: len(results)), node.output()
    msg = results.messages[-1]
    assert msg.view == "rectilinear" and msg.header.frame_id == "rectilinear_optical"
    assert 1 <= msg.header.stamp.sec <= camera.sec and msg.header.stamp.nanosec == 0
    (result,) = msg.results
    assert result.track_id == 4 and result.probe_height_px == 170.0
    assert (result.roi.x_offset, result.roi.y_offset, result.roi.width, result.roi.height) == box
    assert [m.person_id for m in result.ranking] == ["alice", "bob"]
    # Distances: Euclidean between LOMO of the probe crop and the nearest enrolled crop, computed here.
    matcher = Matcher.load("", "lomo")
    x, y, w, h = box
    probe = matcher.describe([image[y:y + h, x:x + w]])
    expected = {name: euclidean_distance(probe, matcher.describe(crops[name])).min() for name in PEOPLE}
    for match in result.ranking:
        assert match.distance == pytest.approx(expected[match.person_id], rel=1e-4)

    response = gallery.call(Forget, person_id="bob")
    assert response.success and response.num_samples == 2, response.message
    assert gallery.listing() == {"alice": 2}
    response = gallery.call(Forget, person_id="carol")
    assert not response.success and "carol" in response.message
    response = gallery.enroll_images("", crops["bob"])
    assert not response.success and "person_id" in response.message and response.num_samples == 0
    response = gallery.enroll_images("bob", enrolment_crops("bob", range(9)))
    assert not response.success and "max_enroll_images 8" in response.message
    grey = [c[:, :, 0].copy() for c in crops["bob"]]
    response = gallery.enroll_images("bob", grey, encoding="mono8")
    assert not response.success and "images[0]" in response.message and "mono8" in response.message
    response = gallery.enroll_images("bob", [person("bob", 20, 10, 0)])
    assert not response.success and "below min_crop_height_px 32" in response.message
    assert gallery.listing() == {"alice": 2}
    assert node.returncode is None


def test_bad_crops_are_skipped_and_logged(ros, tmp_path):
    node, gallery, camera = start(ros, tmp_path / "gallery.sqlite")
    assert gallery.enroll_images("alice", enrolment_crops("alice", (1,))).success
    results = ros.collect(ReIdResultArray, "rectilinear/reid")
    good = (20, 30, 50, 160)
    image = scene([("alice", good)], seed=3)
    bad = {"is empty": (7, (100, 50, 0, 80), 0.9),
           "is outside the 320x240 image": (8, (400, 10, 40, 100), 0.9),
           "below min_crop_height_px": (9, (200, 220, 40, 100), 0.9)}  # clipped to 20 px
    for text, detection in bad.items():
        assert camera.publish_until(node, image, [detection], lambda: text in node.output()), node.output()
    # A frame whose only detection is bad gives an empty result array, not a crash.
    assert ros.wait_for(lambda: any(m.results == [] for m in results.messages), 10), node.output()
    # Bad boxes next to a good one: only the good one is re-identified.
    n = len(results)
    detections = [bad["is empty"], (3, good, 0.8), bad["is outside the 320x240 image"]]
    assert camera.publish_until(node, image, detections, lambda: any(m.results for m in results.messages[n:]))
    (result,) = next(m for m in results.messages[n:] if m.results).results
    assert result.track_id == 3 and result.ranking[0].person_id == "alice"
    # A clipped box is re-identified with its visible part.
    n = len(results)
    overhanging = (290, 100, 60, 200)
    assert camera.publish_until(node, scene([("alice", (290, 100, 30, 140))]), [(5, overhanging, 0.5)],
                                lambda: any(m.results for m in results.messages[n:]))
    (result,) = next(m for m in results.messages[n:] if m.results).results
    assert (result.roi.x_offset, result.roi.y_offset, result.roi.width, result.roi.height) == (290, 100, 30, 140)
    assert result.probe_height_px == 140.0
    assert node.returncode is None


def test_live_track_enrolment_collects_samples_while_frames_are_processed(ros, tmp_path):
    node, gallery, camera = start(ros, tmp_path / "gallery.sqlite")
    boxes = {7: ("alice", (30, 40, 50, 170)), 8: ("bob", (200, 30, 60, 180))}
    image = scene(list(boxes.values()), seed=2)
    detections = [(track, box, 0.9) for track, (_, box) in boxes.items()]
    with streaming(camera, image, detections):
        # Nobody subscribes to the results yet: the node must still collect for the enrolment.
        deadline = time.monotonic() + 20
        while True:
            response = gallery.call(Enroll, person_id="alice", track_id=7, num_samples=3, timeout_s=10.0)
            if "no frames received" not in response.message or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert response.success and response.num_samples == 3, response.message
        response = gallery.call(Enroll, person_id="carol", track_id=99, num_samples=3, timeout_s=5.0)
        assert not response.success and "unknown track id 99" in response.message
        response = gallery.call(Enroll, person_id="bob", track_id=8, num_samples=9, timeout_s=5.0)
        assert not response.success and "num_samples" in response.message

        results = ros.collect(ReIdResultArray, "rectilinear/reid")
        assert ros.wait_for(lambda: len(results), 20, process=node), node.output()
        client = gallery.clients[Enroll]
        future = client.call_async(Enroll.Request(person_id="bob", track_id=8, num_samples=8, timeout_s=0.5))
        sent = time.monotonic()
        assert ros.wait_for(future.done, 20, process=node), node.output()
        answered = time.monotonic()
        response = future.result()
        # 0.5 s at 10 frames/s cannot give 8 samples: what was collected is stored, and the reply says so.
        assert response.success and 1 <= response.num_samples < 8 and "timeout" in response.message, response.message
        assert answered - sent >= 0.45
        during = [t for t in results.times if sent < t < answered]
        assert len(during) >= 3, "frames were not processed while the enrolment waited"

    assert gallery.listing() == {"alice": 3, "bob": response.num_samples}
    # A frame sent after the reply is matched against both live-enrolled people.
    after = camera.sec
    assert camera.publish_until(node, image, detections, lambda: results.messages[-1].header.stamp.sec > after)
    by_track = {r.track_id: r for r in results.messages[-1].results}
    assert by_track[7].ranking[0].person_id == "alice" and by_track[8].ranking[0].person_id == "bob"


def stored_heights(path):
    matcher = Matcher.load("", "lomo")
    with Gallery.open(path, matcher.model_id, matcher.dim, read_only=True) as stored:
        return stored.heights()


def test_enroll_with_a_given_height_stores_it_and_refuses_bad_heights(ros, tmp_path):
    path = tmp_path / "gallery.sqlite"
    node, gallery, _ = start(ros, path)
    crops = [array_to_image(c, "rgb8") for c in enrolment_crops("alice", (1, 2))]
    response = gallery.call(Enroll, person_id="alice", images=crops, height=1.68, height_sigma=0.01)
    assert response.success and response.num_samples == 2, response.message
    assert (response.height, response.height_sigma) == (1.68, 0.01)
    # Without a height the stored one is kept and reported; bob has none (NaN).
    response = gallery.call(Enroll, person_id="bob", images=[array_to_image(enrolment_crops("bob", (3,))[0], "rgb8")])
    assert response.success and math.isnan(response.height) and math.isnan(response.height_sigma)
    for height, sigma, reason in [(3.1, 0.02, "not a person's height (0.3..2.6 m)"),
                                  (0.1, 0.02, "not a person's height"),
                                  (1.7, 0.0, "height_sigma 0 m must be > 0"),
                                  (1.7, math.nan, "height_sigma must be a finite number"),
                                  (0.0, 0.05, "height_sigma 0.05 m given without a height")]:
        response = gallery.call(Enroll, person_id="carol", images=crops, height=height, height_sigma=sigma)
        assert not response.success and reason in response.message and response.num_samples == 0, response.message
    # Neither images nor a track: the height of an enrolled person is set, combined with the stored
    # one by inverse-variance weighting (equal sigmas: the mean, sigma / sqrt(2)).
    response = gallery.call(Enroll, person_id="alice", height=1.70, height_sigma=0.01)
    assert response.success and response.num_samples == 0, response.message
    assert response.height == pytest.approx(1.69) and response.height_sigma == pytest.approx(0.01 / math.sqrt(2))
    response = gallery.call(Enroll, person_id="dave", height=1.70, height_sigma=0.01)
    assert not response.success and "unknown person id 'dave'" in response.message
    listing = gallery.call(ListGallery)
    assert list(listing.person_ids) == ["alice", "bob"] and list(listing.num_samples) == [2, 1]
    assert listing.heights[0] == pytest.approx(1.69) and math.isnan(listing.heights[1])
    assert listing.height_sigmas[0] == pytest.approx(0.01 / math.sqrt(2)) and math.isnan(listing.height_sigmas[1])
    (alice,) = stored_heights(path).items()
    assert alice[0] == "alice" and alice[1] == pytest.approx((1.69, 0.01 / math.sqrt(2)))
    assert node.returncode is None


def test_live_track_enrolment_stores_the_tracks_filtered_height(ros, tmp_path):
    path = tmp_path / "gallery.sqlite"
    node, gallery, camera = start(ros, path)
    boxes = {7: ("alice", (30, 40, 50, 170)), 8: ("bob", (200, 30, 60, 180))}
    image = scene(list(boxes.values()), seed=2)
    heights_pub = ros.node.create_publisher(PersonHeightArray, "persons/heights", PUBLISHER)
    # height_node's filtered estimates: track 7 a plausible person, track 8 implausibly tall.
    estimates = {7: (1.734, 0.012, 6), 8: (3.4, 0.02, 6)}

    def publish_heights():
        msg = PersonHeightArray(header=Header(frame_id="rectilinear_optical"))
        msg.header.stamp.sec = camera.sec
        msg.heights = [PersonHeight(track_id=t, height=h, sigma=s, num_measurements=n)
                       for t, (h, s, n) in estimates.items()]
        heights_pub.publish(msg)
    with streaming(camera, image, [(t, box, 0.9) for t, (_, box) in boxes.items()]), Periodic(publish_heights):
        gallery.wait_for_frames()
        response = gallery.call(Enroll, person_id="alice", track_id=7, num_samples=4, timeout_s=10.0)
        assert response.success and response.num_samples == 4, response.message
        assert "measured height 1.734 ± 0.012 m (6 stereo measurements)" in response.message
        assert (response.height, response.height_sigma) == pytest.approx((1.734, 0.012))
        response = gallery.call(Enroll, person_id="bob", track_id=8, num_samples=2, timeout_s=10.0)
        assert response.success and "measured height not stored: height 3.4 m is not a person's height" \
            in response.message, response.message
        assert math.isnan(response.height)
    # Without height messages the samples are stored and the reply says no height came.
    with streaming(camera, image, [(7, boxes[7][1], 0.9)]):
        response = gallery.call(Enroll, person_id="carol", track_id=7, num_samples=2, timeout_s=10.0)
        assert response.success and "no stereo height of the track received" in response.message
    assert set(stored_heights(path)) == {"alice"}
    assert stored_heights(path)["alice"] == pytest.approx((1.734, 0.012))
    assert node.returncode is None


def test_forget_during_a_live_track_enrolment_cancels_it(ros, tmp_path):
    node, gallery, camera = start(ros, tmp_path / "gallery.sqlite")
    assert gallery.enroll_images("alice", enrolment_crops("alice", (1, 2))).success
    box = (30, 40, 50, 170)
    image = scene([("alice", box)], seed=2)
    # 2 frames/s: 8 samples take 4 s, time enough for the forget to arrive while collecting.
    with streaming(camera, image, [(7, box, 0.9)], period=0.5):
        gallery.wait_for_frames()
        enrolment = gallery.enroll_track_later("alice", 7)
        time.sleep(1.2)
        assert not enrolment.done()
        response = gallery.call(Forget, person_id="alice")
        assert response.success and response.num_samples == 2, response.message
        assert "cancelled 1 pending" in response.message
        assert ros.wait_for(enrolment.done, 10, process=node), node.output()
        reply = enrolment.result()
        assert not reply.success and "forgotten" in reply.message and reply.num_samples == 0, reply.message
        time.sleep(1.0)  # later frames of the track must not bring alice back
    assert gallery.listing() == {}
    # A pending enrolment alone (nothing stored yet) is cancelled too; the id is then unknown.
    with streaming(camera, image, [(7, box, 0.9)], period=0.5):
        enrolment = gallery.enroll_track_later("carol", 7)
        time.sleep(1.2)
        response = gallery.call(Forget, person_id="carol")
        assert response.success and response.num_samples == 0 and "cancelled 1 pending" in response.message
        assert ros.wait_for(enrolment.done, 10, process=node) and not enrolment.result().success
    assert gallery.listing() == {}
    assert not gallery.call(Forget, person_id="carol").success
    assert node.returncode is None


def test_forget_on_one_node_cancels_the_enrolment_another_node_is_collecting(ros, tmp_path):
    params = {**PARAMS, "gallery": str(tmp_path / "gallery.sqlite")}
    first = ros.start("reid_node", params, name="reid_a", remaps=REMAPS)
    second = ros.start("reid_node", params, name="reid_b", remaps=REMAPS)
    forgetting, collecting = GalleryClient(ros, first, "reid_a"), GalleryClient(ros, second, "reid_b")
    camera = Camera(ros)
    assert forgetting.enroll_images("alice", enrolment_crops("alice", (1, 2))).success
    box = (30, 40, 50, 170)
    with streaming(camera, scene([("alice", box)], seed=2), [(7, box, 0.9)], period=0.5):
        collecting.wait_for_frames()
        enrolment = collecting.enroll_track_later("alice", 7)
        time.sleep(1.2)
        response = forgetting.call(Forget, person_id="alice")
        assert response.success and response.num_samples == 2 and "cancelled" not in response.message
        assert ros.wait_for(enrolment.done, 10, process=second), second.output()
        assert not enrolment.result().success and "forgotten" in enrolment.result().message
        time.sleep(1.0)
    assert collecting.listing() == {} and forgetting.listing() == {}
    assert first.returncode is None and second.returncode is None


def test_acknowledged_samples_survive_sigkill(ros, tmp_path):
    path = tmp_path / "gallery.sqlite"
    node, gallery, _ = start(ros, path)
    crops = {"alice": enrolment_crops("alice", (1, 2, 3)), "bob": enrolment_crops("bob", (4,))}
    for name, images in crops.items():
        assert gallery.enroll_images(name, images).success
    node.signal(signal.SIGKILL)
    assert node.wait(10) == -signal.SIGKILL

    # The file holds exactly the acknowledged samples: LOMO of each enrolled crop, computed here.
    matcher = Matcher.load("", "lomo")
    with Gallery.open(path, matcher.model_id, matcher.dim, read_only=True) as stored:
        assert stored.list() == [("alice", 3), ("bob", 1)]
        for name, images in crops.items():
            vectors = np.stack([s.vector for s in stored.samples(name)])
            np.testing.assert_allclose(vectors, matcher.describe(images), rtol=1e-6, atol=1e-7)
            assert all(s.thumbnail is None for s in stored.samples(name))  # store_thumbnails is off

    node, gallery, _ = start(ros, path)
    assert gallery.listing() == {"alice": 3, "bob": 1}
    assert node.returncode is None


def test_gallery_of_another_model_is_refused_at_start(ros, tmp_path):
    path = tmp_path / "gallery.sqlite"
    matcher = Matcher.load("", "lomo")
    Gallery.open(path, matcher.model_id, matcher.dim).close()
    node = ros.start("reid_node", params={**PARAMS, "gallery": str(path), "feature": "gog"})
    assert node.wait(30) == 1
    assert "was made for model_id" in node.output()


def test_live_track_samples_expire_after_retention_and_thumbnails_are_kept_on_request(ros, tmp_path):
    path = tmp_path / "gallery.sqlite"
    node, gallery, camera = start(ros, path, retention_s=1.0, store_thumbnails=True)
    crop = person("alice", 150, 60, 1)
    assert gallery.enroll_images("alice", [crop]).success
    box = (200, 30, 60, 180)
    with streaming(camera, scene([("bob", box)]), [(8, box, 0.9)]):
        deadline = time.monotonic() + 20
        while True:
            response = gallery.call(Enroll, person_id="bob", track_id=8, num_samples=2, timeout_s=5.0)
            if "no frames received" not in response.message or time.monotonic() > deadline:
                break
            time.sleep(0.2)
    assert response.success and response.num_samples == 2, response.message
    # Samples from given images are kept; the live-track ones go once older than 1 s.
    assert ros.wait_for(lambda: gallery.listing() == {"alice": 1}, 10, poll=0.3), node.output()
    assert "expired 2 live-track samples" in node.output()
    # The thumbnail is the enrolled crop at gallery resolution, as lossless PNG.
    matcher = Matcher.load("", "lomo")
    with Gallery.open(path, matcher.model_id, matcher.dim, read_only=True) as stored:
        (sample,) = stored.samples("alice")
    thumbnail = cv2.cvtColor(cv2.imdecode(np.frombuffer(sample.thumbnail, np.uint8), cv2.IMREAD_COLOR),
                             cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(thumbnail, cv2.resize(crop, (48, 128), interpolation=cv2.INTER_AREA))


def test_trained_model_ranks_pku_people_from_another_camera(ros, tmp_path, shared_data):
    """PKU: XQDA trained on 20 other identities; gallery from camera 1, probes from camera 2."""
    dataset = load_dataset(shared_data / "reid" / "pku_reid_62", "pku")
    ids = np.unique(dataset.person_ids)
    extractor = make_extractor("lomo")
    train = np.flatnonzero(np.isin(dataset.person_ids, ids[10:30]))[::2]
    metric = XqdaModel().fit(extract(extractor, dataset.load_images(train)), dataset.person_ids[train])
    model_path = tmp_path / "lomo_xqda.npz"
    save_model(model_path, ReidModel(extractor.name, extractor.settings, extractor.input_size, metric))

    node, gallery, camera = start(ros, tmp_path / "gallery.sqlite", model=str(model_path))
    people = {f"pku{i:03d}": i for i in ids[:3]}

    def images(person, camera_id, count):
        rows = np.flatnonzero((dataset.person_ids == person) & (dataset.camera_ids == camera_id))[:count]
        return dataset.load_images(rows)

    enrolled = {name: images(i, 1, 2) for name, i in people.items()}
    for name, crops in enrolled.items():
        assert gallery.enroll_images(name, crops).success
    probes = {f"pku{ids[k]:03d}": images(ids[k], 2, 1)[0] for k in (0, 2)}
    image = np.full((H, W, 3), 120, np.uint8)
    boxes = {1: (40, 60, 48, 128), 2: (200, 50, 48, 128)}
    for (track, (x, y, w, h)), probe in zip(boxes.items(), probes.values()):
        image[y:y + h, x:x + w] = probe
    results = ros.collect(ReIdResultArray, "rectilinear/reid")
    assert camera.publish_until(node, image, [(t, b, 0.9) for t, b in boxes.items()], lambda: len(results)), \
        node.output()
    by_track = {r.track_id: r for r in results.messages[-1].results}
    model = load_model(model_path)
    for track, (name, probe) in zip(boxes, probes.items()):
        ranking = by_track[track].ranking
        assert ranking[0].person_id == name, [(m.person_id, m.distance) for m in ranking]
        # XQDA distance to the nearest enrolled image, computed here from the model file.
        probe_embedding = model.embed(extract(extractor, [probe]))
        for match in ranking:
            gallery_embeddings = model.embed(extract(extractor, enrolled[match.person_id]))
            expected = model.distance(probe_embedding, gallery_embeddings).min()
            assert match.distance == pytest.approx(expected, rel=1e-4)


def test_detections_frames_behind_their_images_still_pair(ros, tmp_path):
    """A detector 6 frames (0.3 s) behind the images, as under load: the images wait by time
    (pairing_window_s), not by a count of pending stamps, so every frame with detections is
    re-identified, with the image's stamp."""
    node, gallery, camera = start(ros, tmp_path / "gallery.sqlite")
    assert gallery.enroll_images("alice", enrolment_crops("alice", (1, 2))).success
    results = ros.collect(ReIdResultArray, "rectilinear/reid")
    box = (150, 40, 56, 170)
    image = scene([("alice", box)], seed=5)
    lag, frames, period_ns = 6, 40, 50_000_000

    def header(k):
        h = Header(frame_id="rectilinear_optical")
        h.stamp.sec, h.stamp.nanosec = 100 + (k * period_ns) // 10**9, (k * period_ns) % 10**9
        return h
    assert camera.publish_until(node, image, [(4, box, 0.9)], lambda: len(results)), node.output()
    results.messages.clear()
    for k in range(frames + lag):
        if k < frames:
            camera.image_pub.publish(array_to_image(image, "rgb8", header(k)))
        if k >= lag:
            camera.detections_pub.publish(detection_array(header(k - lag), [(4, box, 0.9)]))
        time.sleep(period_ns / 1e9)
    expected = {(header(k).stamp.sec, header(k).stamp.nanosec) for k in range(frames)}
    ros.wait_for(lambda: len(results) >= 0.8 * frames, 10.0, process=node)
    got = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in results.messages}
    assert got <= expected
    # Best effort may lose a few messages on a loaded machine; a count of 4 pending stamps pairs none.
    assert len(got) >= 0.8 * frames, (len(got), node.output())
    assert all(m.results and m.results[0].ranking[0].person_id == "alice" for m in results.messages)
