"""reid_node: 2D re-identification of the detections of one view against the gallery.

Subscribes ``image`` and ``detections`` (paired by identical stamps, or around the image within
the tolerance with ``approximate_sync``; images wait ``pairing_window_s`` for their detections,
which trail them by the detector's time) and publishes ``reid`` (ReIdResultArray, header copied
from the image, ``view`` from the parameter; one result per accepted detection with the box as
cropped, i.e. clipped to the image; an empty array when no detection is usable). A graph runs
one reid_node per view, set up by remapping (config/graph.yaml): the fisheye detector runs on
the dewarped near view, so the fisheye node's ``image`` is ``fisheye/dewarped/image``, the
rectilinear node's ``rectilinear/image_raw``; ``detections`` and ``reid`` are the view's.

``model``: a model file from ``bifocal_train`` (its feature and XQDA metric); empty means no
trained metric: the raw ``feature`` (lomo or gog, default settings) compared by Euclidean
distance, or (``feature: onnx``) the embeddings of the ONNX file ``onnx.model`` compared by
cosine distance (reid/onnx_embedding.py). The gallery file remembers which of these filled it
(for ONNX: the file's hash) and refuses any other.

Services, in the node's private namespace (``/<node>/gallery/...``: a graph runs one reid_node
per view, and two servers of one name would answer at random; both may share one gallery
file): ``gallery/enroll`` from the given crops, or from a live track (one crop per
following frame until ``num_samples`` or ``timeout_s``; the request is a coroutine in its own
callback group, so frames keep being processed while it collects), ``gallery/forget``, ``gallery/list``.
Samples from given images are confirmed; samples from a live track are not, and with
``retention_s`` > 0 they are deleted once older than that. Heights: a live-track enrolment
stores the track's filtered stereo height from ``persons/heights`` (height_node's latest
estimate received while collecting); a request may give the height (``height``,
``height_sigma``), and with neither images nor a track it sets an enrolled person's height.
Each new height is combined with the stored one (inverse-variance weighting); the reply
reports the stored height. A forget cancels the person's
live-track enrolments still collecting and is announced on ``gallery/forgotten``
(std_msgs/String, reliable), so the other reid_nodes on the gallery cancel theirs too.
"""
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import Image, RegionOfInterest
from std_msgs.msg import String

from bifocal_reid_msgs.msg import (GalleryMatch, PersonDetection, PersonDetectionArray, PersonHeightArray,
                                   ReIdResult, ReIdResultArray)
from bifocal_reid_msgs.srv import Enroll, Forget, ListGallery
from bifocal_reid_ros.reid.features import FEATURES
from bifocal_reid_ros.reid.crops import Crop, CropError, Rejection, crop_box, crop_detections, thumbnail_png
from bifocal_reid_ros.reid.enrolment import EnrolmentError, Enrolments, enroll_height, enroll_request_error
from bifocal_reid_ros.reid.gallery import Gallery, GalleryError, UnknownPersonError
from bifocal_reid_ros.reid.matcher import Matcher
from bifocal_reid_ros.reid.onnx_embedding import IMAGENET_MEAN, IMAGENET_STD
from bifocal_reid_ros.ros_io.detections import detections_from_array
from bifocal_reid_ros.ros_io.diagnostics import DIAGNOSTICS_PARAMS, InputMonitor, sync_params
from bifocal_reid_ros.ros_io.image import ImageConversionError, rgb_pixels
from bifocal_reid_ros.ros_io.parameters import Param, ParameterSchema
from bifocal_reid_ros.ros_io.qos import EVENTS, PUBLISHER, SENSOR_SUBSCRIBER
from bifocal_reid_ros.ros_io.rejections import RejectionLog
from bifocal_reid_ros.ros_io.spin import StartupError, main_for
from bifocal_reid_ros.ros_io.sync import stamp_key

VIEWS = ("fisheye", "rectilinear")


def _three_reason(name: str):
    return lambda v: None if len(v) == 3 else f"{name} = {v!r} must have one value per RGB channel (3)"


ONNX_EMBEDDING_PARAMS = [
    Param("onnx.model", "", "ONNX re-id embedding file (N x 3 x H x W in, N x D out): for `feature` onnx, "
          "and for a `model` file trained on ONNX embeddings (its hash must match)", read_only=True),
    Param("onnx.input_height", 0, "crop height the ONNX model takes; 0 = its static input size [px]",
          min=0, max=4096, read_only=True),
    Param("onnx.input_width", 0, "crop width the ONNX model takes; 0 = its static input size [px]",
          min=0, max=4096, read_only=True),
    Param("onnx.mean", list(IMAGENET_MEAN), "per-channel RGB mean subtracted from pixel / 255 (a model file "
          "keeps its own)", read_only=True, check=_three_reason("onnx.mean")),
    Param("onnx.std", list(IMAGENET_STD), "per-channel RGB divisor after the mean (a model file keeps its own)",
          read_only=True, check=_three_reason("onnx.std")),
]


def onnx_options(values) -> dict:
    """Collect the ONNX embedding's file and settings from the parameters (``make_extractor("onnx", ...)``)."""
    size = (values["onnx.input_height"], values["onnx.input_width"])
    return {"model": values["onnx.model"], "input_size": size if any(size) else None,
            "mean": values["onnx.mean"], "std": values["onnx.std"]}


PARAMS = [
    Param("view", "fisheye", "camera view whose detections are re-identified (the results' view; the "
          "topics are set by remapping)", choices=VIEWS, read_only=True),
    Param("model", "", "model file from bifocal_train (feature + XQDA metric); empty = no trained metric: "
          "the raw `feature` with Euclidean distance (cosine for onnx embeddings)", read_only=True),
    Param("feature", "lomo", "feature used when `model` is empty (a model names its own)", choices=FEATURES,
          read_only=True),
    *ONNX_EMBEDDING_PARAMS,
    Param("gallery", "", "SQLite gallery file, created if absent (required: where biometric data is kept)",
          read_only=True, check=lambda v: None if v.strip() else "gallery: a file path is required"),
    Param("top_k", 5, "gallery persons ranked per detection", min=1, max=1000),
    Param("min_crop_height_px", 32, "detections (and enrolment images) lower than this after clipping "
          "to the image are rejected [px]", min=1, max=100000),
    Param("store_thumbnails", False, "keep a PNG crop per gallery sample (off: only feature vectors are "
          "stored, for privacy)", read_only=True),
    Param("max_enroll_images", 50, "most images per enrolment request, and most samples from a live track",
          min=1, max=10000),
    Param("retention_s", 0.0, "delete samples enrolled from live tracks once older than this [s]; 0 = keep",
          min=0.0, max=1e9, read_only=True),
    # The detections trail the images by the detector's time (newest frame wins there; seconds on
    # a machine loaded far beyond its cores): images wait for them by time, not by count; 16
    # images cap the memory (7 MB each at 1936x1216 rgb8).
    *sync_params(queue_size=16, window_s=1.0), *DIAGNOSTICS_PARAMS,
]
# Expiry runs this often relative to retention_s, within these bounds [s].
_EXPIRY_FRACTION, _EXPIRY_MIN_S, _EXPIRY_MAX_S = 0.25, 0.5, 60.0


@dataclass
class FrameProbes:
    """The probes of one frame: crops with their descriptors, and the detections rejected."""

    crops: list[Crop]
    rejected: list[Rejection]
    descriptors: np.ndarray  # (len(crops), dim)


def frame_probes(matcher: Matcher, image_msg: Image, detections_msg: PersonDetectionArray,
                 min_height_px: int, tracks=None) -> FrameProbes:
    """Return the crops and descriptors of the detections (only ``tracks`` unless None) in the image.

    Raises ImageConversionError or CropError for an image that cannot be used at all.
    """
    image = rgb_pixels(image_msg)
    crops, rejected = crop_detections(image, detections_from_array(detections_msg), min_height_px, tracks)
    descriptors = matcher.describe([c.pixels for c in crops]) if crops else np.empty((0, matcher.dim), np.float32)
    return FrameProbes(crops, rejected, descriptors)


def result_array(header, view: str, crops: list[Crop], rankings) -> ReIdResultArray:
    """Return the ReIdResultArray of ``view``: one result per crop with its gallery ranking."""
    msg = ReIdResultArray(header=header, view=view)
    for crop, ranking in zip(crops, rankings):
        x, y, w, h = crop.box
        msg.results.append(ReIdResult(
            track_id=crop.track_id, roi=RegionOfInterest(x_offset=x, y_offset=y, width=w, height=h),
            probe_height_px=float(crop.probe_height_px),
            ranking=[GalleryMatch(person_id=p, distance=d) for p, d in ranking]))
    return msg


class ReidNode(Node):
    """The reid_node (module docstring): re-identifies one view's detections against the gallery."""

    def __init__(self, **options):  # rclpy Node options (bifocal_container: cli_args)
        super().__init__("reid_node", **options)
        self.schema = ParameterSchema(PARAMS)
        values = self.schema.declare(self)
        self.view = values["view"]
        try:
            self.matcher = Matcher.load(values["model"], values["feature"], onnx_options(values))
            self.gallery = Gallery.open(Path(values["gallery"]).expanduser(), self.matcher.model_id,
                                        self.matcher.dim, values["store_thumbnails"])
        except (ValueError, OSError) as err:  # GalleryError is a ValueError
            raise StartupError(str(err)) from None
        if values["model"] and values["feature"] != self.matcher.extractor.name:
            self.get_logger().warning(f"feature {values['feature']!r} ignored: the model uses "
                                      f"{self.matcher.extractor.name!r}")
        self._reject = RejectionLog(self)
        self.enrolments = Enrolments()
        self.answers: dict[int, Future] = {}  # id of a collection -> the future its enrol request awaits
        self.frame_waiters: list[Future] = []  # live-track enrolments waiting for a frame of an idle node
        self.latest_tracks = None  # track ids of the latest paired detections
        # A live-track enrolment needs the frames even while nobody subscribes to reid.
        self.inputs = InputMonitor(self._reject, self.schema,
                                   keep_alive=lambda: bool(self.enrolments.collecting or self.frame_waiters))
        # Rejections name the topics as remapped.
        self.image_topic, self.detections_topic = (self.resolve_topic_name(t) for t in ("image", "detections"))
        self.sync = self.inputs.pairing(("image", "detections"), on_reject=lambda key, why: self._reject(
            self.image_topic if key == "image" else self.detections_topic, why))
        self.result_pub = self.inputs.publisher(ReIdResultArray, "reid", PUBLISHER)
        self.inputs.subscribe(Image, "image", lambda m: self._on_message("image", m), SENSOR_SUBSCRIBER)
        self.inputs.subscribe(PersonDetectionArray, "detections",
                              lambda m: self._on_message("detections", m), SENSOR_SUBSCRIBER)
        # An awaiting callback holds its group busy: in the node's default group it would stop
        # the frames it waits for. Reentrant: enrolments may also wait side by side.
        self.create_service(Enroll, "~/gallery/enroll", self._on_enroll, callback_group=ReentrantCallbackGroup())
        self.create_service(Forget, "~/gallery/forget", self._on_forget)
        self.create_service(ListGallery, "~/gallery/list", self._on_list)
        # Another reid_node on the same gallery may be collecting the person a forget removes.
        self.forgotten_pub = self.create_publisher(String, "gallery/forgotten", EVENTS)
        self.create_subscription(String, "gallery/forgotten", lambda m: self._cancel_enrolments(m.data), EVENTS)
        # Filtered stereo heights of the tracks, stored with a live-track enrolment.
        self.create_subscription(PersonHeightArray, "persons/heights", self._on_heights, SENSOR_SUBSCRIBER)
        if values["retention_s"] > 0:
            period = min(max(values["retention_s"] * _EXPIRY_FRACTION, _EXPIRY_MIN_S), _EXPIRY_MAX_S)
            self.create_timer(period, self._expire)
            self._expire()
        self.get_logger().info(
            f"view {self.view}: {self.image_topic} + {self.detections_topic} -> {self.result_pub.topic_name}; "
            f"matcher {self.matcher.model_id[:60]} ({self.matcher.dim} dims); gallery {self.gallery.path} "
            f"with {len(self.gallery.list())} persons")

    # -- frames -------------------------------------------------------------------------

    def _on_message(self, key: str, msg):
        pair = self.sync.add(key, stamp_key(msg.header), msg)
        if pair is not None:
            self._on_frame(pair["image"], pair["detections"])

    def _on_frame(self, image_msg: Image, detections_msg: PersonDetectionArray):
        self.latest_tracks = {d.track_id for d in detections_msg.detections}
        for waiter in self.frame_waiters:
            if not waiter.done():
                waiter.set_result(True)
        publish = self.result_pub.get_subscription_count() > 0
        # Without subscribers only the tracks being enrolled are described.
        tracks = None if publish else self.enrolments.tracks() & self.latest_tracks
        if not publish and not tracks:
            return
        values = self.schema.values
        try:
            frame = frame_probes(self.matcher, image_msg, detections_msg, values["min_crop_height_px"], tracks)
        except (ImageConversionError, CropError) as err:
            return self._reject(self.image_topic, str(err))
        for rejection in frame.rejected:
            self._reject("detection", rejection.reason)
        self._collect(stamp_key(image_msg.header), frame)
        if not publish:
            return
        try:
            rankings = self.matcher.rank(self.gallery, frame.descriptors, values["top_k"]) if frame.crops else []
        except GalleryError as err:
            return self._reject("frame", f"gallery: {err}")
        self.result_pub.publish(result_array(image_msg.header, self.view, frame.crops, rankings))

    def _collect(self, frame_key, frame: FrameProbes):
        samples = [(c.track_id, d, c.pixels) for c, d in zip(frame.crops, frame.descriptors)]
        for collection in self.enrolments.add_frame(frame_key, samples, self._thumbnail):
            self._answer(collection)

    def _answer(self, collection):
        """Wake the enrol request waiting for ``collection``."""
        future = self.answers.get(id(collection))
        if future is not None and not future.done():
            future.set_result(None)

    def _on_heights(self, msg: PersonHeightArray):
        self.enrolments.add_heights((h.track_id, h.height, h.sigma, h.num_measurements) for h in msg.heights)

    def _thumbnail(self, pixels):
        return thumbnail_png(pixels, self.matcher.input_size) if self.gallery.store_thumbnails else None

    def _expire(self):
        try:
            removed = self.gallery.expire(self.schema.values["retention_s"])
        except GalleryError as err:
            return self.get_logger().error(f"expiry failed: {err}")
        if removed:
            self.get_logger().info(f"expired {removed} live-track samples older than "
                                   f"{self.schema.values['retention_s']} s")

    # -- services -----------------------------------------------------------------------

    def _refuse(self, service: str, reason: str):
        self._reject(service, reason)
        return False, reason, 0

    async def _on_enroll(self, request, response):
        response.success, response.message, response.num_samples = await self._enroll(request)
        try:
            response.height, response.height_sigma = self.gallery.heights().get(request.person_id, (math.nan,) * 2)
        except GalleryError as err:
            response.height = response.height_sigma = math.nan
            self.get_logger().error(f"gallery/enroll: stored height unreadable: {err}")
        if response.success:
            self.get_logger().info(f"gallery/enroll: {response.message}")
        return response

    async def _enroll(self, request):
        values = self.schema.values
        track_id = None if request.track_id == PersonDetection.TRACK_NONE else request.track_id
        height, error = enroll_height(request.height, request.height_sigma)
        error = error or enroll_request_error(request.person_id, track_id, request.num_samples,
                                              request.timeout_s, len(request.images), values["max_enroll_images"],
                                              height_given=height is not None)
        if error:
            return self._refuse("gallery/enroll", error)
        if track_id is None and not request.images:
            return self._set_height(request.person_id, height)
        if track_id is None:
            return self._enroll_images(request.person_id, request.images, values["min_crop_height_px"], height)
        return await self._enroll_track(request.person_id, request.track_id, request.num_samples,
                                        request.timeout_s, height)

    def _set_height(self, person_id: str, height):
        try:
            stored = self.gallery.set_height(person_id, *height)
        except GalleryError as err:  # also an unknown person
            return self._refuse("gallery/enroll", f"{err}; nothing stored")
        return True, f"height of {person_id!r} is now {stored[0]:.3f} ± {stored[1]:.3f} m", 0

    def _enroll_images(self, person_id: str, images, min_height_px: int, height):
        crops = []
        for index, image_msg in enumerate(images):
            try:
                crop = rgb_pixels(image_msg)
                crop_box(crop, (0, 0, crop.shape[1], crop.shape[0]), min_height_px)
            except (ImageConversionError, CropError) as err:
                return self._refuse("gallery/enroll", f"images[{index}]: {err}; nothing stored")
            crops.append(crop)
        return self._store(person_id, self.matcher.describe(crops), [self._thumbnail(c) for c in crops],
                           f"from {len(crops)} images", confirmed=True, height=height)

    async def _next_frame(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for the next paired frame, the inputs subscribed meanwhile."""
        future = Future(executor=self.executor)
        self.frame_waiters.append(future)
        self.inputs.update()
        timer = self.create_timer(timeout_s, lambda: future.done() or future.set_result(False))
        try:
            await future
        finally:
            self.destroy_timer(timer)
            self.frame_waiters.remove(future)

    async def _enroll_track(self, person_id: str, track_id: int, num_samples: int, timeout_s: float, given):
        try:
            return await self._collect_track(person_id, track_id, num_samples, timeout_s, given)
        finally:
            self.inputs.update()  # idle again unless a subscriber or another enrolment needs the frames

    async def _collect_track(self, person_id: str, track_id: int, num_samples: int, timeout_s: float, given):
        if not self.inputs.active:  # idle: the tracks of the last frame seen are stale
            self.latest_tracks = None
            await self._next_frame(timeout_s)
        if self.latest_tracks is None:
            return self._refuse("gallery/enroll", f"track {track_id}: no frames received on {self.image_topic} "
                                                  f"+ {self.detections_topic} yet")
        if track_id not in self.latest_tracks:
            return self._refuse("gallery/enroll", f"unknown track id {track_id}: not in the latest detections "
                                                  f"(tracks {sorted(self.latest_tracks)})")
        collection = self.enrolments.start(person_id, track_id, num_samples)
        future = self.answers[id(collection)] = Future(executor=self.executor)

        def time_out():
            collection.time_out()
            self._answer(collection)
        timer = self.create_timer(timeout_s, time_out)
        try:
            await future
        finally:
            self.destroy_timer(timer)
            self.enrolments.end(collection)
            del self.answers[id(collection)]
        try:
            samples = collection.samples(given, timeout_s)
        except EnrolmentError as err:
            return self._refuse("gallery/enroll", str(err))
        return self._store(person_id, samples.descriptors, samples.thumbnails, samples.source, confirmed=False,
                           source_track=track_id, height=samples.height)

    def _store(self, person_id, descriptors, thumbnails, source: str, **kwargs):
        try:
            stored = self.gallery.enroll(person_id, descriptors, thumbnails, **kwargs)
        except GalleryError as err:
            return self._refuse("gallery/enroll", f"{err}; nothing stored")
        return True, f"stored {stored} samples of {person_id!r} {source}", stored

    def _cancel_enrolments(self, person_id: str) -> int:
        """Cancel the live-track enrolments of ``person_id`` still collecting.

        They would store the person again when they end; returns how many.
        """
        cancelled = self.enrolments.forget(person_id)
        for collection in cancelled:
            self._answer(collection)
        return len(cancelled)

    def _on_forget(self, request, response):
        pending = self._cancel_enrolments(request.person_id)
        cancelled = f"; cancelled {pending} pending live-track enrolment(s)" if pending else ""
        unknown = None
        try:
            response.num_samples = self.gallery.forget(request.person_id)
        except UnknownPersonError as err:
            unknown = err
        except GalleryError as err:
            response.success, response.message, _ = self._refuse("gallery/forget", str(err) + cancelled)
            return response
        # Announced even for an id this gallery lacks: another reid_node may be collecting it now.
        self.forgotten_pub.publish(String(data=request.person_id))
        if unknown is not None and not pending:
            response.success, response.message, _ = self._refuse("gallery/forget", str(unknown))
            return response
        response.success = True
        response.message = f"forgot {request.person_id!r} and its {response.num_samples} samples{cancelled}"
        self.get_logger().info(f"gallery/forget: {response.message}")
        return response

    def _on_list(self, _request, response):
        try:
            entries, heights = self.gallery.list(), self.gallery.heights()
        except GalleryError as err:
            self._reject("gallery/list", str(err))
            return response
        response.person_ids = [p for p, _ in entries]
        response.num_samples = [n for _, n in entries]
        unknown = (math.nan, math.nan)
        response.heights = [heights.get(p, unknown)[0] for p, _ in entries]
        response.height_sigmas = [heights.get(p, unknown)[1] for p, _ in entries]
        return response

    def destroy_node(self):
        """Close the gallery and destroy the node."""
        self.gallery.close()
        return super().destroy_node()


main = main_for(ReidNode, "reid_node")
