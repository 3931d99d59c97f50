"""camera_node's per-camera device settings, camera status and stored calibration.

``<cam>.*`` parameters become ``CameraSettings`` (Aravis) or ``DeviceSettings`` (UVC);
``CameraStatus`` reports a streaming camera on ``/diagnostics``; ``CameraInfoStore`` reads
and writes ``<cam>.camera_info_url`` (camera_calibration_parsers YAML, as ROS camera
drivers accept) and turns a calibration into the camera's ``rig.<cam>.*`` parameters.
"""
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from bifocal_reid_ros.capture.aravis import PIXEL_FORMATS, TRIGGER_ACTIVATIONS, TRIGGERS, CameraSettings
from bifocal_reid_ros.capture.sources import DeviceSettings
from bifocal_reid_ros.rig.camera_info import read_camera_info, write_camera_info
from bifocal_reid_ros.rig.rig import CAMERAS, camera_to_parameters
from bifocal_reid_ros.ros_io.camera_info import CameraInfoError, model_from_camera_info
from bifocal_reid_ros.ros_io.parameters import Param

ARAVIS_PREFIX = "aravis:"
_FILE_URL = "file://"


def _url_reason(url: str) -> str | None:
    if url and not url.startswith(_FILE_URL):
        return f"camera_info_url '{url}' must be empty or a {_FILE_URL} URL"
    return None


def _fourcc_reason(fourcc: str) -> str | None:
    if fourcc and len(fourcc) != 4:
        return f"fourcc '{fourcc}' must be four characters (e.g. MJPG, YUYV)"
    return None


def settings_params(cam: str) -> list[Param]:
    """Return the device settings parameters of camera ``cam``.

    Per-camera device settings; ``aravis:`` means GenICam cameras only, UVC devices take
    width, height, frame_rate and fourcc.
    """
    c = f"{cam}."
    return [
        Param(c + "width", 0, f"image width asked of the device (aravis, UVC) [px]; 0 = rig.{cam}.width",
              min=0, max=65535),
        Param(c + "height", 0, f"image height asked of the device (aravis, UVC) [px]; 0 = rig.{cam}.height",
              min=0, max=65535),
        Param(c + "offset_x", 0, "aravis: left edge of the region of interest on the sensor [px]", min=0, max=65535),
        Param(c + "offset_y", 0, "aravis: top edge of the region of interest on the sensor [px]", min=0, max=65535),
        Param(c + "pixel_format", "Mono8", "aravis: pixel format, published as mono8, bayer_rggb8/grbg8/gbrg8/"
              "bggr8, rgb8 or the camera's YUV 4:2:2 layout (uyvy/yuv422 or yuyv)", choices=tuple(PIXEL_FORMATS)),
        Param(c + "frame_rate", 0.0, "frame rate: aravis free run (0 = rate_hz), or asked of a UVC device "
              "(0 = its own) [Hz]", min=0.0, max=1000.0),
        Param(c + "exposure_auto", False, "aravis: continuous automatic exposure"),
        Param(c + "exposure_us", 10000.0, "aravis: exposure time while exposure_auto is false [us]",
              min=1.0, max=1e8),
        Param(c + "gain_auto", False, "aravis: continuous automatic gain"),
        Param(c + "gain_db", 0.0, "aravis: gain while gain_auto is false [dB]", min=-100.0, max=100.0),
        Param(c + "packet_size", 0, "aravis GigE Vision: stream packet size [bytes]; 0 = negotiate the largest "
              "the network carries (changing it restarts the stream)", min=0, max=65535),
        Param(c + "packet_resend", True, "aravis GigE Vision: ask the camera to resend lost packets"),
        Param(c + "buffers", 8, "aravis: stream buffer pool size (changing it restarts the stream)", min=1, max=256),
        Param(c + "trigger", "software", "aravis: software (the node triggers both cameras together at "
              "rate_hz), hardware (trigger_line, e.g. the other camera's exposure output or an external "
              "source) or free_run (the camera's frame_rate; two free-running cameras pair only when their "
              "clocks and frames are synchronised, e.g. by PTP)", choices=TRIGGERS),
        Param(c + "trigger_line", "Line0", "aravis: hardware trigger input line"),
        Param(c + "trigger_activation", "RisingEdge", "aravis: hardware trigger activation",
              choices=TRIGGER_ACTIVATIONS),
        Param(c + "ptp", False, "aravis: IEEE 1588 (PTP) clock synchronisation on the camera (needs a PTP master "
              "on its network, e.g. ptp4l); with both cameras on PTP one clock offset serves both, so "
              "their stamps keep their true difference (changing it restarts the stream)"),
        Param(c + "fourcc", "", "UVC/V4L2 devices: pixel format asked of the device (e.g. MJPG, YUYV); "
              "empty = its own", check=_fourcc_reason),
        Param(c + "camera_info_url", "", f"{_FILE_URL} camera_calibration_parsers YAML of this camera; "
              f"its intrinsics replace rig.{cam}.*, {cam}/set_camera_info writes it; empty = rig.{cam}.*",
              read_only=True, check=_url_reason),
    ]


def aravis_settings(values, cam: str) -> CameraSettings:
    """Return the GenICam settings of camera ``cam`` from parameter values (sizes and rate default to the rig's)."""
    c = f"{cam}."
    return CameraSettings(
        width=values[c + "width"] or values[f"rig.{cam}.width"],
        height=values[c + "height"] or values[f"rig.{cam}.height"],
        offset_x=values[c + "offset_x"], offset_y=values[c + "offset_y"],
        pixel_format=values[c + "pixel_format"], frame_rate=values[c + "frame_rate"] or values["rate_hz"],
        exposure_auto=values[c + "exposure_auto"], exposure_us=values[c + "exposure_us"],
        gain_auto=values[c + "gain_auto"], gain_db=values[c + "gain_db"],
        packet_size=values[c + "packet_size"], packet_resend=values[c + "packet_resend"],
        buffers=values[c + "buffers"], trigger=values[c + "trigger"], trigger_line=values[c + "trigger_line"],
        trigger_activation=values[c + "trigger_activation"], ptp=values[c + "ptp"])


def device_settings(values, cam: str) -> DeviceSettings:
    """Return the UVC device settings of camera ``cam`` from parameter values (sizes default to the rig's)."""
    c = f"{cam}."
    return DeviceSettings(width=values[c + "width"] or values[f"rig.{cam}.width"],
                          height=values[c + "height"] or values[f"rig.{cam}.height"],
                          frame_rate=values[c + "frame_rate"], fourcc=values[c + "fourcc"])


class CameraStatus:
    """Diagnostics status of one camera of an AravisPair.

    ``/diagnostics`` status of one camera of an AravisPair: ERROR while it is lost, WARN
    while its frames find no partner, OK while it streams.
    """

    def __init__(self, node_name: str, cam: str, pair):
        self.name, self.cam, self.pair = f"{node_name}: {cam} camera", cam, pair
        self._dropped = 0

    def __call__(self) -> DiagnosticStatus:
        """Return the camera's current DiagnosticStatus."""
        camera, pair = self.pair.cameras[self.cam], self.pair
        device = camera.camera  # None while the camera is lost
        dropped = pair.matcher.dropped[self.cam]
        offset = pair.offsets[self.cam].offset_ns
        values = {"device": camera.device_id, "state": camera.state, "frames": camera.frames,
                  "unmatched frames dropped": dropped, "reconnects": camera.reconnects,
                  "incomplete buffers": camera.incomplete + (device.incomplete if device is not None else 0),
                  "pairs": pair.matcher.pairs, "published alone": pair.singles,
                  "pairs dropped (publisher behind)": pair.overflow,
                  "clock offset [s]": "" if offset is None else f"{offset / 1e9:.6f}",
                  "clock offset from": camera.clock}
        follows = pair.leader and pair.leader != self.cam
        if follows:
            values["exposure and gain follow"] = pair.leader
        if camera.state != "streaming":
            level, message = DiagnosticStatus.ERROR, f"{camera.state}: {camera.error}; reconnecting"
        elif follows and pair.follow_error:
            level, message = DiagnosticStatus.WARN, f"cannot follow {pair.leader}'s exposure: {pair.follow_error}"
        elif dropped > self._dropped:
            level, message = DiagnosticStatus.WARN, (
                f"{dropped - self._dropped} frames without a partner within pair_slop_s dropped"
                + (" (free-running cameras expose at unrelated times unless synchronised: trigger them)"
                   if camera.settings.trigger == "free_run" else ""))
        else:
            level, message = DiagnosticStatus.OK, "streaming"
        self._dropped = dropped
        return DiagnosticStatus(level=level, name=self.name, message=message, hardware_id=camera.device_id,
                                values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


class CameraInfoStore:
    """Calibration files of the cameras, from their ``<cam>.camera_info_url`` (file:// only)."""

    def __init__(self, values):
        self.paths = {cam: Path(url[len(_FILE_URL):]) if url else None
                      for cam in CAMERAS for url in [values[f"{cam}.camera_info_url"]]}

    def load_all(self) -> dict:
        """rig.<cam>.* values from every camera_info_url (a missing or bad file raises ValueError)."""
        values = {}
        for cam, path in self.paths.items():
            if path is not None:
                try:
                    values.update(camera_to_parameters(cam, read_camera_info(path)))
                except OSError as err:
                    raise ValueError(f"{cam}.camera_info_url: {err}") from None
        return values

    def store(self, cam: str, msg, image_size, set_values) -> tuple[bool, str]:
        """Apply and write the calibration of a camera.

        Apply the calibration ``msg`` of the camera delivering ``image_size`` (width, height)
        through ``set_values(rig values) -> results``, then write it.
        """
        if (msg.width, msg.height) != tuple(image_size):
            return False, (f"CameraInfo size {msg.width}x{msg.height} differs from the {cam} images "
                           f"({image_size[0]}x{image_size[1]}); calibration not stored")
        try:
            model = model_from_camera_info(msg)
        except CameraInfoError as err:
            return False, f"{err}; calibration not stored"
        refused = [r.reason for r in set_values(camera_to_parameters(cam, model)) if not r.successful]
        if refused:
            return False, f"{refused[0]}; calibration not stored"
        path = self.paths[cam]
        if path is None:
            return True, f"applied to rig.{cam}.*; not saved to a file ({cam}.camera_info_url is empty)"
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_camera_info(model, path, cam)
        except OSError as err:
            return False, f"applied, but {path} cannot be written: {err}"
        return True, f"stored in {path}"
