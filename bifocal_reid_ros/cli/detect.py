"""bifocal_detect: run a monocular people detector on a video, an image folder or a bag.

SOURCE is a video file, an image folder or glob, or a rosbag2 folder/file (``--topic`` names its
sensor_msgs/Image topic). Backends: ``appearance`` (multi-scale HOG over a person-height range
with calibrated boxes, perception/appearance.py), ``hog`` (plain OpenCV HOG) or ``onnx`` (a
YOLO-family ONNX export given with ``--model``, perception/onnx_detection.py). The stereo
backend needs the rig's rectified pair: it runs in detector_node (``backend: stereo``).

The frames are taken as one fixed camera's: the appearance backend learns the scene's
perspective (person height by foot row) from its own detections and then searches each person
size only where it can stand, spread over frames (``--phases``: a third of the sizes per frame, one
of them on the whole frame, and the previous frame's people re-found around where they were; this
needs consecutive frames: with ``--every`` > 1 give ``--phases 1``; ``--perspective off``: every
frame whole at every size, e.g. for a folder of unrelated images).

Output: ``--format json`` prints one JSON document, per frame ``{"frame", "stamp_ns"?, "boxes":
[[x, y, w, h], ...] (pixels), "scores": [...]}``; ``text`` (default) one line per frame.
``--draw DIR`` writes each processed frame with its boxes as PNG.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from bifocal_reid_ros.cli.parser import ArgumentParser, positive_float, positive_int
from bifocal_reid_ros.perception.appearance import AppearanceDetector, AppearanceSettings, SequenceDetector
from bifocal_reid_ros.perception.detection import HogDetector, HogSettings
from bifocal_reid_ros.perception.onnx_detection import LAYOUTS, OnnxDetectionModel, OnnxDetectorSettings, \
    OnnxPersonDetector

BACKENDS = ("appearance", "hog", "onnx")


def _bag_frames(path: Path, topic: str | None):
    from bifocal_reid_ros.bags.storage import BagError, BagReader, deserialize
    from bifocal_reid_ros.ros_io.image import ImageConversionError, convert_encoding, image_to_array
    with BagReader(path) as bag:
        images = [t.name for t in bag.topics() if t.msgtype == "sensor_msgs/msg/Image"]
        if topic is None:
            if len(images) != 1:
                raise ValueError(f"{path}: {len(images)} image topics ({', '.join(images) or 'none'}): "
                                 "name one with --topic")
            topic = images[0]
        elif topic not in images:
            raise ValueError(f"{path}: no sensor_msgs/Image topic {topic} "
                             f"(image topics: {', '.join(images) or 'none'})")
        for _, msgtype, stamp, raw in bag.messages([topic]):
            try:
                msg = deserialize(raw, msgtype)
                pixels = image_to_array(msg)
                if msg.encoding not in ("rgb8", "mono8"):
                    pixels = convert_encoding(pixels, msg.encoding, "rgb8")
            except (BagError, ImageConversionError, ValueError) as err:
                print(f"warning: {topic} at {stamp} ns skipped: {err}", file=sys.stderr)
                continue
            yield stamp, np.ascontiguousarray(pixels)


def frames(source: str, topic: str | None):
    """(stamp_ns or None, RGB/grey uint8 image) of every frame of ``source``."""
    path = Path(source)
    is_bag = path.suffix in (".mcap", ".db3") or \
        (path.is_dir() and (any(path.glob("*.mcap")) or any(path.glob("*.db3"))))
    if is_bag:
        yield from _bag_frames(path, topic)
        return
    from bifocal_reid_ros.capture.sources import EndOfStream, FrameReadError, SourceError, open_source
    try:
        src = open_source(source, loop=False)
    except SourceError as err:
        raise ValueError(str(err)) from None
    try:
        while True:
            try:
                yield None, src.read()
            except FrameReadError as err:
                print(f"warning: {err}", file=sys.stderr)
            except EndOfStream:
                return
    finally:
        src.close()


def draw(image: np.ndarray, detections) -> np.ndarray:
    """BGR copy of ``image`` with the boxes and scores drawn."""
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR if image.ndim == 2 else cv2.COLOR_RGB2BGR)
    for d in detections:
        x, y, w, h = (int(round(v)) for v in d.box)
        cv2.rectangle(out, (x, y), (x + w, y + h), (0, 255, 0), 2)
        cv2.putText(out, f"{d.score:.2f}", (x, max(10, y - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 255, 0), 1)
    return out


def build_parser() -> ArgumentParser:
    """Return the argument parser of bifocal_detect."""
    p = ArgumentParser(prog="bifocal_detect", description=__doc__)
    p.add_argument("source", help="video file, image folder or glob, or rosbag2 folder/file")
    p.add_argument("--topic", help="image topic of a bag (default: its only sensor_msgs/Image topic)")
    p.add_argument("--backend", choices=BACKENDS, default="appearance")
    p.add_argument("--min-height", type=positive_float, default=48.0, help="smallest person [px] (appearance)")
    p.add_argument("--max-height", type=positive_float, default=600.0, help="largest person [px] (appearance)")
    p.add_argument("--threshold", type=float, default=0.3, help="minimum SVM margin of a window hit")
    p.add_argument("--model", help="ONNX detector file (onnx)")
    p.add_argument("--layout", choices=LAYOUTS, default="auto", help="output layout of --model (onnx)")
    p.add_argument("--class-id", type=int, default=0, help="class of a person in --model (onnx; COCO: 0)")
    p.add_argument("--score-threshold", type=float, default=0.25, help="lowest kept score (onnx)")
    p.add_argument("--nms-iou", type=float, default=0.45, help="NMS overlap (onnx)")
    p.add_argument("--input-size", type=positive_int, nargs=2, metavar=("H", "W"),
                   help="network input for a model with dynamic dims (onnx)")
    p.add_argument("--perspective", choices=("learn", "off"), default="learn",
                   help="learn the scene's perspective and narrow the search by it (appearance)")
    p.add_argument("--phases", type=positive_int, default=3,
                   help="spread the sizes searched over this many consecutive frames (appearance; 1: all every frame)")
    p.add_argument("--every", type=positive_int, default=1, help="process every N-th frame")
    p.add_argument("--max-frames", type=positive_int, help="stop after this many processed frames")
    p.add_argument("--format", choices=("text", "json"), default="text")
    p.add_argument("--draw", type=Path, metavar="DIR", help="write annotated frames (PNG) here")
    return p


def make_detector(args):
    """Build the detector the arguments choose; ValueError (OnnxModelError for the model file) when bad."""
    if args.backend == "onnx":
        if not args.model:
            raise ValueError("--backend onnx needs --model (the ONNX file)")
        return OnnxPersonDetector(OnnxDetectionModel(args.model, args.layout, args.input_size),
                                  OnnxDetectorSettings(args.class_id, args.score_threshold, args.nms_iou))
    if args.backend == "appearance":
        detector = AppearanceDetector(AppearanceSettings(args.min_height, max(args.min_height, args.max_height),
                                                         hit_threshold=args.threshold))
        return SequenceDetector(detector, phases=args.phases) if args.perspective == "learn" else detector
    return HogDetector(HogSettings(resize=1.0, hit_threshold=args.threshold))


def main(argv=None) -> int:
    """Run the bifocal_detect command; return its exit code (0 on success, 2 for bad settings, 1 for bad input)."""
    args = build_parser().parse_args(argv)
    try:
        detector = make_detector(args)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.draw:
        args.draw.mkdir(parents=True, exist_ok=True)
    results, times = [], []
    try:
        for index, (stamp, image) in enumerate(frames(args.source, args.topic)):
            if index % args.every:
                continue
            start = time.perf_counter()
            found = detector.detect(image)
            times.append(time.perf_counter() - start)
            entry = {"frame": index, **({} if stamp is None else {"stamp_ns": int(stamp)}),
                     "boxes": [[round(float(v), 1) for v in d.box] for d in found],
                     "scores": [round(float(d.score), 4) for d in found]}
            results.append(entry)
            if args.format == "text":
                print(f"frame {index}: {len(found)} people " +
                      " ".join(f"[{', '.join(f'{v:.0f}' for v in b)}]" for b in entry["boxes"]), flush=True)
            if args.draw:
                cv2.imwrite(str(args.draw / f"frame_{index:06d}.png"), draw(image, found))
            if args.max_frames and len(results) >= args.max_frames:
                break
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    if not results:
        print(f"error: {args.source}: no frames read", file=sys.stderr)
        return 1
    if args.format == "json":
        perspective = getattr(detector, "perspective", None)
        json.dump({"source": str(args.source), "backend": args.backend, "frames": results,
                   "ms_per_frame_median": round(1e3 * float(np.median(times)), 1),
                   **({} if perspective is None else {"perspective": {"slope": perspective.slope,
                                                                      "offset_px": perspective.offset}})},
                  sys.stdout, indent=1)
        print()
    else:
        print(f"{len(results)} frames, median {1e3 * np.median(times):.0f} ms per frame", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
