"""GenICam cameras (GigE Vision, USB3 Vision) through Aravis 0.8, without ROS.

Python reaches Aravis through GObject introspection with Debian's ``python3-gi``: only its
``gi`` package is loaded from Debian's dist-packages (putting that whole folder on the path
would let Debian's numpy and friends shadow the venv's). ``make setup`` installs
``gir1.2-aravis-0.8`` (which pulls in libaravis and python3-gi) and ``aravis-tools``.

``list_devices`` names the devices as Aravis lists them; ``AravisCamera`` opens one by that
id, checks ``CameraSettings`` against the limits the device reports (a refusal quotes
them), applies them and streams from a buffer pool. Frames carry the device timestamp,
the host arrival time and the device frame id. ``StreamingCamera`` runs one camera in a
thread: it reopens the device when it disappears and hands frames to a callback.
"""
from __future__ import annotations

import importlib.util
import sys
import threading
import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from bifocal_reid_ros.capture.sources import SourceError

_DEBIAN_GI = Path("/usr/lib/python3/dist-packages/gi")

# Parameter value -> GenICam PixelFormat entries that deliver it, and the ROS encoding.
# YUV422 is whichever 4:2:2 layout the camera has (SFNC name first, GigE Vision 1.x second).
PIXEL_FORMATS = {
    "Mono8": (("Mono8",), "mono8"),
    "BayerRG8": (("BayerRG8",), "bayer_rggb8"),
    "BayerGR8": (("BayerGR8",), "bayer_grbg8"),
    "BayerGB8": (("BayerGB8",), "bayer_gbrg8"),
    "BayerBG8": (("BayerBG8",), "bayer_bggr8"),
    "RGB8": (("RGB8", "RGB8Packed"), "rgb8"),
    "YUV422": (("YUV422_8_UYVY", "YUV422Packed", "YUV422_8", "YUV422_YUYV_Packed"), None),
}
_ENCODING_OF_ENTRY = {"YUV422_8_UYVY": "uyvy", "YUV422Packed": "yuv422", "YUV422_8": "yuyv",
                      "YUV422_YUYV_Packed": "yuv422_yuy2"}
_CHANNELS = {"mono8": 1, "rgb8": 3, "uyvy": 2, "yuv422": 2, "yuyv": 2, "yuv422_yuy2": 2,
             "bayer_rggb8": 1, "bayer_grbg8": 1, "bayer_gbrg8": 1, "bayer_bggr8": 1}
TRIGGERS = ("free_run", "software", "hardware")
TRIGGER_ACTIVATIONS = ("RisingEdge", "FallingEdge", "AnyEdge", "LevelHigh", "LevelLow")
# Settings a camera takes while it streams; the others change the payload or the stream
# and need the acquisition restarted.
LIVE_SETTINGS = ("frame_rate", "exposure_auto", "exposure_us", "gain_auto", "gain_db", "trigger",
                 "trigger_line", "trigger_activation")
FAKE_PREFIX = "Fake_"  # Aravis's in-process simulated camera ("Fake_1"), enabled on demand
# GigE Vision's clock latch: a command, the latched value in ticks, the tick frequency.
LATCH_FEATURES = ("GevTimestampControlLatch", "GevTimestampValue", "GevTimestampTickFrequency")
PTP_FEATURES = ("PtpEnable", "GevIEEE1588")  # SFNC name first, GigE Vision 1.x (e.g. the Mako) second


class AravisError(SourceError):
    """Aravis cannot be used, the device is not there, or a setting is refused; says why."""


@dataclass(frozen=True)
class CameraSettings:
    """Settings of one GenICam camera; those in LIVE_SETTINGS change without restarting the acquisition."""

    width: int = 0            # 0 = the whole sensor width
    height: int = 0           # 0 = the whole sensor height
    offset_x: int = 0
    offset_y: int = 0
    pixel_format: str = "Mono8"
    frame_rate: float = 10.0  # free run only
    exposure_auto: bool = False
    exposure_us: float = 10000.0
    gain_auto: bool = False
    gain_db: float = 0.0
    packet_size: int = 0      # GigE Vision; 0 = negotiate the largest the path carries
    packet_resend: bool = True
    buffers: int = 8
    trigger: str = "free_run"
    trigger_line: str = "Line0"
    trigger_activation: str = "RisingEdge"
    ptp: bool = False         # IEEE 1588 clock synchronisation on the camera

    def restart_needed(self, other: CameraSettings) -> bool:
        """Return True when going from ``other`` to these settings needs an acquisition restart."""
        return any(getattr(self, f.name) != getattr(other, f.name)
                   for f in fields(self) if f.name not in LIVE_SETTINGS)


@dataclass(frozen=True)
class DeviceInfo:
    """One camera Aravis found."""

    id: str
    protocol: str
    address: str
    vendor: str
    model: str
    serial: str

    def __str__(self):
        return f"{self.id} ({self.protocol} {self.address}, {self.vendor} {self.model}, serial {self.serial})"


@dataclass(frozen=True)
class Frame:
    """One complete frame of a camera, with the camera's and the host's timestamps."""

    pixels: np.ndarray
    encoding: str
    device_ns: int   # the camera's timestamp of the exposure, in its own clock
    host_ns: int     # host wall-clock time at which the frame began to arrive
    frame_id: int


_aravis = None


def load_aravis():
    """Return the ``Aravis`` introspection module; AravisError says what to install when it is missing."""
    global _aravis
    if _aravis is not None:
        return _aravis
    if "gi" not in sys.modules and importlib.util.find_spec("gi") is None:
        init = _DEBIAN_GI / "__init__.py"
        if not init.is_file():
            raise AravisError("Aravis needs python3-gi (apt-get install gir1.2-aravis-0.8; make setup does it)")
        spec = importlib.util.spec_from_file_location("gi", init, submodule_search_locations=[str(_DEBIAN_GI)])
        module = importlib.util.module_from_spec(spec)
        sys.modules["gi"] = module
        spec.loader.exec_module(module)
    import gi
    try:
        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis
    except (ValueError, ImportError) as err:
        raise AravisError(f"Aravis 0.8 is not installed ({err}): apt-get install gir1.2-aravis-0.8 "
                          "(make setup does it)") from None
    _aravis = Aravis
    return Aravis


def aravis_available() -> str | None:
    """None when Aravis can be used, else the reason."""
    try:
        load_aravis()
    except AravisError as err:
        return str(err)
    return None


def list_devices(fake: bool = False) -> list[DeviceInfo]:
    """Every device Aravis sees now (with ``fake``, its in-process simulated camera too)."""
    aravis = load_aravis()
    if fake:
        aravis.enable_interface("Fake")
    aravis.update_device_list()
    return [DeviceInfo(aravis.get_device_id(i), aravis.get_device_protocol(i) or "",
                       aravis.get_device_address(i) or "", aravis.get_device_vendor(i) or "",
                       aravis.get_device_model(i) or "", aravis.get_device_serial_nbr(i) or "")
            for i in range(aravis.get_n_devices())]


def _bounds(pair) -> tuple:
    return pair[0], pair[1]


class AravisCamera:
    """One open GenICam device. Not thread-safe: one thread configures and reads it."""

    def __init__(self, device_id: str):
        aravis = self._aravis = load_aravis()
        from gi.repository import GLib
        self._glib_error = GLib.Error
        self.device_id = device_id
        fake = device_id.startswith(FAKE_PREFIX)
        if fake:
            aravis.enable_interface("Fake")
        try:
            self.camera = aravis.Camera.new(device_id)
        except GLib.Error as err:
            seen = list_devices(fake)
            raise AravisError(f"Aravis device '{device_id}' cannot be opened ({err.message}); Aravis sees "
                              + ("; ".join(map(str, seen)) if seen else "no devices")) from None
        self.device = self.camera.get_device()
        self.lost = False
        self.device.connect("control-lost", self._on_control_lost)
        if self.camera.is_gv_device() and self.device.get_device_address().get_address().get_is_loopback():
            # The packet-socket fast path listens on a network interface; it never sees
            # loopback traffic (a simulated camera on 127.0.0.1).
            self.device.set_stream_options(aravis.GvStreamOption.PACKET_SOCKET_DISABLED)
        self.stream = None
        self.settings = None
        self.incomplete = 0

    def _on_control_lost(self, *_):
        self.lost = True

    # --- settings -----------------------------------------------------------------------
    def _entry(self, pixel_format: str) -> str | None:
        available = self.camera.dup_available_pixel_formats_as_strings()
        return next((e for e in PIXEL_FORMATS[pixel_format][0] if e in available), None)

    def check(self, s: CameraSettings) -> str | None:
        """Why the device cannot take ``s`` (quoting its own limits), or None."""
        cam = self.camera
        sensor, region = cam.get_sensor_size(), cam.get_region()
        width, height = s.width or sensor[0], s.height or sensor[1]
        # A camera's Width maximum shrinks by its current OffsetX (likewise for height): the
        # bound that matters is the one at offset 0; the offset is checked against the sensor below.
        (w_low, w_high), (h_low, h_high) = _bounds(cam.get_width_bounds()), _bounds(cam.get_height_bounds())
        for name, value, (low, high), inc in (
                ("width", width, (w_low, min(sensor[0], w_high + region.x)), cam.get_width_increment()),
                ("height", height, (h_low, min(sensor[1], h_high + region.y)), cam.get_height_increment())):
            if not low <= value <= high:
                return f"{name} {value} is outside the camera's [{low}, {high}]"
            if inc > 1 and (value - low) % inc:
                return f"{name} {value} is not {low} plus a multiple of the camera's increment {inc}"
        for name, offset, size, full in (("offset_x", s.offset_x, width, sensor[0]),
                                         ("offset_y", s.offset_y, height, sensor[1])):
            if offset + size > full:
                return f"{name} {offset} + size {size} exceeds the camera's sensor ({full} px)"
        if s.pixel_format not in PIXEL_FORMATS:
            return f"pixel_format '{s.pixel_format}' is not one of {', '.join(PIXEL_FORMATS)}"
        if self._entry(s.pixel_format) is None:
            return (f"pixel_format '{s.pixel_format}' is not offered by the camera (it offers "
                    f"{', '.join(cam.dup_available_pixel_formats_as_strings())})")
        if s.trigger not in TRIGGERS:
            return f"trigger '{s.trigger}' is not one of {', '.join(TRIGGERS)}"
        if s.trigger == "free_run":
            if not cam.is_frame_rate_available():
                return "the camera has no frame rate control (use a trigger)"
            low, high = _bounds(cam.get_frame_rate_bounds())
            if not low <= s.frame_rate <= high:
                return f"frame_rate {s.frame_rate} Hz is outside the camera's [{low}, {high}] Hz"
        elif s.trigger == "software" and not cam.is_software_trigger_supported():
            return "the camera has no software trigger"
        elif s.trigger == "hardware":
            sources = cam.dup_available_trigger_sources()
            if s.trigger_line not in sources:
                return f"trigger_line '{s.trigger_line}' is not a trigger source of the camera ({', '.join(sources)})"
            activations = self.device.dup_available_enumeration_feature_values_as_strings("TriggerActivation")
            if s.trigger_activation not in activations:
                return (f"trigger_activation '{s.trigger_activation}' is not offered by the camera "
                        f"({', '.join(activations)})")
        if s.exposure_auto:
            if not cam.is_exposure_auto_available():
                return "exposure_auto: the camera has no automatic exposure"
        else:
            low, high = _bounds(cam.get_exposure_time_bounds())
            if not low <= s.exposure_us <= high:
                return f"exposure_us {s.exposure_us} is outside the camera's [{low}, {high}] us"
        if s.gain_auto:
            if not cam.is_gain_auto_available():
                return "gain_auto: the camera has no automatic gain"
        elif cam.is_gain_available():
            low, high = _bounds(cam.get_gain_bounds())
            if not low <= s.gain_db <= high:
                return f"gain_db {s.gain_db} is outside the camera's [{low}, {high}] dB"
        elif s.gain_db:
            return "gain_db: the camera has no gain control"
        if s.ptp and self._ptp_feature() is None:
            return f"ptp: the camera has no IEEE 1588 control ({' / '.join(PTP_FEATURES)})"
        if s.packet_size:
            if not cam.is_gv_device():
                return "packet_size applies to GigE Vision cameras only"
            low, high = _bounds(self.device.get_integer_feature_bounds("GevSCPSPacketSize"))
            if not low <= s.packet_size <= high:
                return f"packet_size {s.packet_size} is outside the camera's [{low}, {high}] bytes"
        return None

    def _ptp_feature(self) -> str | None:
        return next((f for f in PTP_FEATURES if self.camera.is_feature_available(f)), None)

    def apply(self, s: CameraSettings) -> None:
        """Check and apply ``s``; settings outside LIVE_SETTINGS restart the acquisition."""
        reason = self.check(s)
        if reason:
            raise AravisError(f"{self.device_id}: {reason}")
        streaming = self.stream is not None
        restart = streaming and (self.settings is None or s.restart_needed(self.settings))
        if restart:
            self.stop()
        try:
            self._write(s, full=not streaming or restart)
        except self._glib_error as err:
            raise AravisError(f"{self.device_id}: the camera refused the settings ({err.message})") from None
        self.settings = s
        if restart:
            self.start()

    def _write(self, s: CameraSettings, full: bool) -> None:
        cam, auto = self.camera, self._aravis.Auto
        if full:
            sensor = cam.get_sensor_size()
            cam.set_region(s.offset_x, s.offset_y, s.width or sensor[0], s.height or sensor[1])
            cam.set_pixel_format_from_string(self._entry(s.pixel_format))
            if cam.is_gv_device():
                if s.packet_size:
                    cam.gv_set_packet_size(s.packet_size)
                else:
                    cam.gv_auto_packet_size()
            ptp = self._ptp_feature()
            if ptp is not None:
                cam.set_boolean(ptp, s.ptp)
        # Aravis's set_frame_rate switches the frame trigger off, so the trigger comes after it.
        if s.trigger == "free_run":
            cam.set_frame_rate(s.frame_rate)
            cam.clear_triggers()
        else:
            cam.set_trigger("Software" if s.trigger == "software" else s.trigger_line)
            if s.trigger == "hardware":
                cam.set_string("TriggerActivation", s.trigger_activation)
        if cam.is_exposure_auto_available():
            cam.set_exposure_time_auto(auto.CONTINUOUS if s.exposure_auto else auto.OFF)
        if not s.exposure_auto:
            cam.set_exposure_time(s.exposure_us)
        if cam.is_gain_auto_available():
            cam.set_gain_auto(auto.CONTINUOUS if s.gain_auto else auto.OFF)
        if not s.gain_auto and cam.is_gain_available():
            cam.set_gain(s.gain_db)

    def readback(self) -> dict:
        """Return what the camera reports now (for logs and tests)."""
        cam = self.camera
        region = cam.get_region()
        return {"width": region.width, "height": region.height, "offset_x": region.x, "offset_y": region.y,
                "pixel_format": cam.get_pixel_format_as_string(), "frame_rate": cam.get_frame_rate(),
                "exposure_us": cam.get_exposure_time(),
                "gain_db": cam.get_gain() if cam.is_gain_available() else 0.0,
                "trigger_mode": cam.get_string("TriggerMode"), "trigger_source": cam.get_string("TriggerSource"),
                "packet_size": cam.gv_get_packet_size() if cam.is_gv_device() else 0}

    @property
    def encoding(self) -> str:
        """Return the ROS encoding of the camera's current pixel format."""
        entry = self.camera.get_pixel_format_as_string()
        return _ENCODING_OF_ENTRY.get(entry) or next(
            enc for name, (entries, enc) in PIXEL_FORMATS.items() if entry in entries)

    # --- streaming ----------------------------------------------------------------------
    def start(self) -> None:
        """Create the stream with ``settings.buffers`` buffers and start the acquisition."""
        self.stream = self.camera.create_stream(None, None)
        if self.camera.is_gv_device():
            resend = self._aravis.GvStreamPacketResend
            self.stream.set_property("packet-resend", resend.ALWAYS if self.settings.packet_resend else resend.NEVER)
            # A socket buffer sized to the payload: a whole frame arrives in a burst.
            self.stream.set_property("socket-buffer", self._aravis.GvStreamSocketBuffer.AUTO)
        payload = self.camera.get_payload()
        for _ in range(self.settings.buffers):
            self.stream.push_buffer(self._aravis.Buffer.new_allocate(payload))
        region = self.camera.get_region()
        self._shape = (region.height, region.width, _CHANNELS[self.encoding])
        self._encoding = self.encoding
        self.camera.start_acquisition()

    def stop(self) -> None:
        """Stop the acquisition and drop the stream (also when the device is gone)."""
        if self.stream is None:
            return
        try:
            self.camera.stop_acquisition()
        except self._glib_error:
            pass  # the device is gone; the stream is dropped all the same
        self.stream = None

    def trigger(self) -> None:
        """Send a software trigger to the camera."""
        self.camera.software_trigger()

    def latch(self) -> tuple[int, int, int] | None:
        """(device time [ns], host time before, after) of a clock latch, or None when the camera has none."""
        if not all(self.camera.is_feature_available(f) for f in LATCH_FEATURES):
            return None
        frequency = self.camera.get_integer(LATCH_FEATURES[2])
        before = time.time_ns()
        self.camera.execute_command(LATCH_FEATURES[0])
        ticks = self.camera.get_integer(LATCH_FEATURES[1])
        after = time.time_ns()
        return ticks * 1_000_000_000 // frequency, before, after

    def read(self, timeout_s: float) -> Frame | None:
        """Return the next complete frame, or None after ``timeout_s`` (incomplete ones are counted)."""
        buffer = self.stream.timeout_pop_buffer(int(timeout_s * 1e6))
        if buffer is None:
            return None
        try:
            if buffer.get_status() != self._aravis.BufferStatus.SUCCESS:
                self.incomplete += 1
                return None
            height, width, channels = self._shape
            pixels = np.frombuffer(buffer.get_data(), np.uint8, count=height * width * channels)
            pixels = pixels.reshape((height, width) if channels == 1 else self._shape)
            return Frame(pixels, self._encoding, buffer.get_timestamp(), buffer.get_system_timestamp(),
                         buffer.get_frame_id())
        finally:
            self.stream.push_buffer(buffer)

    def close(self) -> None:
        """Stop and release the camera."""
        self.stop()
        self.camera = self.device = None


class StreamingCamera:
    """One camera in its own thread: opens, configures and streams; reconnects when it is lost.

    ``on_frame(frame)`` runs in the camera's thread. The camera counts as lost when Aravis
    reports the control channel lost, or no frame arrived for ``lost_after_s`` while one was
    due (free run, or since a software trigger; a hardware-triggered camera may just be
    idle); it is then reopened every ``retry_s``.
    """

    def __init__(self, device_id: str, settings: CameraSettings, on_frame, lost_after_s: float = 2.0,
                 retry_s: float = 1.0, on_latch=None, latch_period_s: float = 10.0):
        self.device_id, self.on_frame, self.on_latch = device_id, on_frame, on_latch
        self.latch_period_s, self._latched_at = latch_period_s, None
        self.clock = "frame arrival"  # how device time maps to host time: frame arrival or clock latch
        self._can_latch = on_latch is not None
        self.lost_after_s, self.retry_s = lost_after_s, retry_s
        self._settings, self._pending = settings, None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.camera: AravisCamera | None = None
        self.state, self.error = "opening", ""
        self.frames = self.reconnects = self.incomplete = 0
        self._waiting_since = None  # first software trigger not answered by a frame yet
        self.camera = self._open()  # the first open reports problems to the caller
        self._thread = threading.Thread(target=self._run, name=f"aravis {device_id}", daemon=True)
        self._thread.start()

    def _open(self) -> AravisCamera:
        camera = AravisCamera(self.device_id)
        try:
            camera.apply(self._settings)
            camera.start()
        except Exception:
            camera.close()
            raise
        self.state, self.error = "streaming", ""
        return camera

    @property
    def settings(self) -> CameraSettings:
        """Return the settings the camera is asked for."""
        return self._settings

    def check(self, settings: CameraSettings) -> str | None:
        """Return why the open camera cannot take ``settings``, or None (also while it is lost)."""
        with self._lock:
            camera = self.camera
            return camera.check(settings) if camera is not None else None

    def exposure_gain(self) -> tuple[float, float] | None:
        """Return the exposure [us] and gain [dB] the camera uses now (its auto loops' choice), or None."""
        with self._lock:
            if self.camera is None or self.state != "streaming":
                return None
            try:
                got = self.camera.readback()
            except Exception:  # noqa: BLE001 - a vanishing device raises GLib errors
                return None
            return got["exposure_us"], got["gain_db"]

    def update(self, settings: CameraSettings) -> None:
        """Apply ``settings`` in the camera's thread (live where the camera allows)."""
        with self._lock:
            if settings != self._settings:
                self._pending = settings

    def trigger(self) -> None:
        """Trigger the camera while it streams; a failure is kept in ``error``."""
        with self._lock:
            if self.camera is not None and self.state == "streaming":
                if self._waiting_since is None:
                    self._waiting_since = time.monotonic()
                try:
                    self.camera.trigger()
                except Exception as err:  # noqa: BLE001 - a vanished device raises GLib errors
                    self.error = f"software trigger failed: {err}"

    def _lose(self, reason: str) -> None:
        with self._lock:
            self.state, self.error, self._waiting_since = "lost", reason, None
            if self.camera is not None:
                self.incomplete += self.camera.incomplete
                self.camera.close()
                self.camera = None

    def _run(self) -> None:
        self._last_frame = time.monotonic()
        while not self._stop.is_set():
            try:
                self._step()
            except Exception as err:  # noqa: BLE001 - GLib errors of a vanishing device; the thread must live
                self._lose(f"{type(err).__name__}: {err}")
                self._stop.wait(self.retry_s)

    def _step(self) -> None:
        """One turn of the camera thread: reopen a lost camera, apply new settings, read a frame."""
        if self.camera is None:
            try:
                camera = self._open()
            except AravisError as err:
                self.error = str(err)
                self._stop.wait(self.retry_s)
                return
            with self._lock:
                self.camera = camera
            self.reconnects += 1
            self._last_frame, self._latched_at = time.monotonic(), None
        self._latch_when_due()
        with self._lock:
            pending, self._pending = self._pending, None
        if pending is not None:
            try:
                self.camera.apply(pending)
                self._settings = pending
            except AravisError as err:
                self.error = str(err)
        frame = self.camera.read(0.1)
        now = time.monotonic()
        if frame is not None:
            self._last_frame, self._waiting_since = now, None
            self.frames += 1
            self.on_frame(frame)
            return
        if self._settings.trigger == "free_run":
            silent_since = self._last_frame
        else:
            silent_since = self._waiting_since if self._waiting_since is not None else now
        if self.camera.lost:
            self._lose("the camera's control channel was lost")
        elif now - silent_since > self.lost_after_s:
            self._lose(f"no frame for {self.lost_after_s:.1f} s")

    def _latch_when_due(self) -> None:
        now = time.monotonic()
        if not self._can_latch or (self._latched_at is not None and now - self._latched_at < self.latch_period_s):
            return
        self._latched_at = now
        try:
            sample = self.camera.latch()
        except Exception as err:  # noqa: BLE001 - a latch that fails must not cost the camera
            sample, self.error = None, f"clock latch failed ({err}); stamps from frame arrival"
        if sample is None:
            self._can_latch, self.clock = False, "frame arrival"
            return
        self.clock = "clock latch"
        self.on_latch(*sample)

    def close(self, timeout_s: float = 1.0) -> None:
        """Stop the camera thread and close the camera.

        A thread still busy after ``timeout_s`` is inside an Aravis call to a device that has
        gone (each control command then waits out its retries, seconds): it is left to end
        with the process (a daemon thread), and the camera it holds is not closed under it.
        """
        self._stop.set()
        self._thread.join(timeout=timeout_s)
        if self._thread.is_alive():
            return
        with self._lock:
            if self.camera is not None:
                self.camera.close()
                self.camera = None
