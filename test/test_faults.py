"""Faults over real DDS: kill -9 a node of a running graph and restart it (outputs resume
within a few seconds), a publisher vanishing or a stream ending leaves subscribers running,
and a read-only or full gallery gives a clear service error instead of a crash."""
import os
import resource
import shlex
import signal
import subprocess
import time
from contextlib import contextmanager

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import Image

from bifocal_reid_msgs.srv import Enroll
from bifocal_reid_ros.rig.rig import save_rig
from rigs import rig_for_size

import test_dewarp_node as dewarp_t
import test_reid_node as reid_t

W, H = 160, 120
RESUME_S = 10.0  # "the graph resumes within a few seconds" (a gross bound: CameraInfo must arrive first, CI is loaded)


def frames_folder(path, count=12):
    path.mkdir()
    rng = np.random.default_rng(5)
    for i in range(count):
        cv2.imwrite(str(path / f"f{i:03d}.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    return path


@pytest.fixture
def small_graph(ros, tmp_path):
    rig_path = tmp_path / "rig.yaml"
    save_rig(rig_for_size(W, H), rig_path)
    folder = frames_folder(tmp_path / "frames")
    camera_params = {"fisheye.source": str(folder), "rectilinear.source": str(folder), "rate_hz": 10.0}

    def camera(**extra):
        return ros.start("camera_node", params_file=rig_path, params={**camera_params, **extra})

    def dewarp():
        return ros.start("dewarp_node", params_file=rig_path, params=dewarp_t.DEWARP)
    return camera, dewarp


def resume_time(ros, collector, process, timeout=20.0):
    """Seconds from now until ``collector`` gets a message newer than now, or None."""
    start = time.monotonic()
    n = len(collector)
    if not ros.wait_for(lambda: any(t > start for t in collector.times[n:]), timeout, process=process):
        return None
    return next(t for t in collector.times[n:] if t > start) - start


def test_kill_9_and_restart_of_each_node_resumes_the_outputs(ros, small_graph):
    make_camera, make_dewarp = small_graph
    out = ros.collect(Image, "stereo/rectilinear/image_rect")
    camera, dewarp = make_camera(), make_dewarp()
    assert ros.wait_for(lambda: len(out) >= 3, 30, process=dewarp), dewarp.output() + camera.output()

    # The subscriber dies: nothing arrives; its restart resumes the outputs.
    dewarp.signal(signal.SIGKILL)
    assert dewarp.wait(5) == -signal.SIGKILL
    dewarp = make_dewarp()
    took = resume_time(ros, out, dewarp)
    assert took is not None and took < RESUME_S, (took, dewarp.output())

    # The publisher dies: the subscriber keeps running and resumes when the publisher is back.
    camera.signal(signal.SIGKILL)
    assert camera.wait(5) == -signal.SIGKILL
    time.sleep(2.0)
    assert dewarp.returncode is None
    camera = make_camera()
    took = resume_time(ros, out, camera)
    assert took is not None and took < RESUME_S, (took, camera.output())
    assert dewarp.returncode is None and camera.returncode is None


def test_stream_ending_mid_graph_leaves_subscribers_running(ros, small_graph):
    make_camera, make_dewarp = small_graph
    out = ros.collect(Image, "stereo/rectilinear/image_rect")
    dewarp = make_dewarp()
    camera = make_camera(loop=False)  # 12 frames, then the end of the stream
    assert camera.wait(30) == 0, camera.output()
    assert "end of stream" in camera.output()
    time.sleep(1.0)
    assert dewarp.returncode is None, dewarp.output()
    n = len(out)
    camera = make_camera()
    assert ros.wait_for(lambda: len(out) > n, 20, process=dewarp), dewarp.output()


# Opt-out for machines that allow no user or mount namespaces: the read-only and full gallery
# tests that need one then skip instead of failing.
NO_NAMESPACE_OPT_OUT = "BIFOCAL_TEST_NO_NAMESPACES"
# A user namespace needs no privilege (root without CAP_SYS_ADMIN, as in CI, or any user); a
# plain mount namespace is the fallback for root where user namespaces are switched off.
NAMESPACES = (("unshare", "-r", "-m"), ("unshare", "-m"))


class SmallFilesystem:
    """A tmpfs of ``size`` at ``path``, mounted in a mount namespace of its own (a context manager).

    A holder process keeps the namespace alive; nodes started under ``prefix`` (nsenter) see
    the tmpfs, DDS reaches them as usual (same network namespace), and nothing is mounted
    outside: the mount ends with the namespace. Fails when neither a user nor a mount
    namespace can be made, unless the environment opts out (NO_NAMESPACE_OPT_OUT=1): nothing
    else covers a read-only file system (nor, for root, which ignores file permissions, a
    read-only file).
    """

    def __init__(self, path, size):
        self.path, self.holder, failures = path, None, []
        path.mkdir()
        mount = f"mount -t tmpfs -o size={size} tmpfs {shlex.quote(str(path))} && echo mounted && exec sleep infinity"
        for unshare in NAMESPACES:
            try:
                holder = subprocess.Popen([*unshare, "sh", "-c", mount], stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True)
            except OSError as error:
                failures.append(f"{' '.join(unshare)}: {error}")
                continue
            if holder.stdout.readline().strip() == "mounted":
                self.holder, self.user_namespace = holder, "-r" in unshare
                break
            holder.wait()
            failures.append(f"{' '.join(unshare)}: {holder.stderr.read().strip() or holder.returncode}")
        if self.holder is None:
            reason = "cannot mount a tmpfs in a namespace (" + "; ".join(failures) + ")"
            if os.environ.get(NO_NAMESPACE_OPT_OUT) == "1":
                pytest.skip(f"{reason}; {NO_NAMESPACE_OPT_OUT}=1 opts out")
            pytest.fail(f"{reason}: the read-only and full gallery are untested; set {NO_NAMESPACE_OPT_OUT}=1 "
                        "to skip on a machine without user or mount namespaces")

    @property
    def prefix(self) -> tuple:
        """The command that runs a program inside the namespace."""
        return ("nsenter", "-t", str(self.holder.pid), *(("-U",) if self.user_namespace else ()), "-m", "--")

    def remount_read_only(self):
        subprocess.run([*self.prefix, "mount", "-o", "remount,ro", str(self.path)], check=True, capture_output=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.holder.kill()
        self.holder.wait()
        self.holder.stdout.close()
        self.holder.stderr.close()


@contextmanager
def file_size_limit(limit: int):
    """Processes started inside inherit RLIMIT_FSIZE = ``limit`` bytes (no privilege needed, and
    root is bound too); Python ignores SIGXFSZ, so an over-long write fails with EFBIG."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit if hard == resource.RLIM_INFINITY else min(limit, hard), hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))


def test_gallery_beyond_the_file_size_limit_gives_a_clear_error(ros, tmp_path):
    path = tmp_path / "gallery.sqlite"
    with file_size_limit(1 << 20):
        node, gallery, _ = reid_t.start(ros, path)
    assert gallery.enroll_images("alice", reid_t.enrolment_crops("alice", (1,))).success
    assert gallery.enroll_images("bob", reid_t.enrolment_crops("bob", (2,))).success
    # 1 MB holds a few LOMO samples (~107 kB each): a batch of 8 does not fit. SQLite reports
    # EFBIG as an I/O error (ENOSPC on a full disk is the tmpfs test's "disk is full").
    response = gallery.call(Enroll, person_id="carol", images=[
        reid_t.array_to_image(c, "rgb8") for c in reid_t.enrolment_crops("alice", range(8))])
    assert not response.success and f"gallery {path}: disk I/O error" in response.message, response.message
    assert gallery.listing() == {"alice": 1, "bob": 1} and node.returncode is None
    assert gallery.enroll_images("dave", reid_t.enrolment_crops("bob", (3,))).success  # room for one more
    assert node.stop() == 0


# Root ignores file permissions; in a user namespace of its own without a uid map it keeps its
# uid (and so owns its files) but loses the capabilities that override permissions on them.
PERMISSIONS_BOUND = ("unshare", "-U")


def unprivileged_prefix(folder) -> tuple:
    """Return the command under which a process is refused writing a file without write permission.

    Empty when this process already is; ``PERMISSIONS_BOUND`` for root. Fails when neither
    works, unless the environment opts out (NO_NAMESPACE_OPT_OUT=1).
    """
    probe = folder / "permission_probe"
    probe.touch(mode=0o444)
    probe.chmod(0o444)
    try:
        for prefix in ((), PERMISSIONS_BOUND):
            try:
                done = subprocess.run([*prefix, "sh", "-c", f"true 2>/dev/null >> {shlex.quote(str(probe))} || exit 3"])
            except OSError:
                continue
            if done.returncode == 3:  # refused (not: the namespace could not be made)
                return prefix
    finally:
        probe.unlink()
    reason = f"file permissions bind this process neither directly nor under {' '.join(PERMISSIONS_BOUND)}"
    if os.environ.get(NO_NAMESPACE_OPT_OUT) == "1":
        pytest.skip(f"{reason}; {NO_NAMESPACE_OPT_OUT}=1 opts out")
    pytest.fail(f"{reason}: a read-only gallery file is untested; set {NO_NAMESPACE_OPT_OUT}=1 to skip")


def test_read_only_gallery_file_gives_a_clear_error_unprivileged(ros, tmp_path):
    prefix = unprivileged_prefix(tmp_path)
    folder = tmp_path / "galleries"  # not tmp_path itself: the node logs go there
    folder.mkdir()
    path = folder / "gallery.sqlite"
    node, gallery, _ = reid_t.start(ros, path)
    assert gallery.enroll_images("alice", reid_t.enrolment_crops("alice", (1,))).success
    assert node.stop() == 0
    path.chmod(0o444)
    folder.chmod(0o555)  # no journal file can be created next to it either
    try:
        # Unlike a read-only file system (tmpfs test: reads served, writes refused), a file
        # without write permission is refused at start, by name and reason.
        node, _, _ = reid_t.start(ros, path, prefix=prefix)
        assert node.wait(30) == 1, node.output()
        assert f"cannot start: gallery {path}: file is read-only" in node.output(), node.output()
    finally:
        folder.chmod(0o755)
        path.chmod(0o644)


def test_read_only_and_full_gallery_give_clear_errors(ros, tmp_path):
    with SmallFilesystem(tmp_path / "fs", "1m") as fs:
        path = fs.path / "gallery.sqlite"
        node, gallery, _ = reid_t.start(ros, path, prefix=fs.prefix)
        assert gallery.enroll_images("alice", reid_t.enrolment_crops("alice", (1,))).success
        assert gallery.enroll_images("bob", reid_t.enrolment_crops("bob", (2,))).success
        # 1 MB holds a few LOMO samples (~107 kB each): a batch of 8 does not fit.
        response = gallery.call(Enroll, person_id="carol", images=[
            reid_t.array_to_image(c, "rgb8") for c in reid_t.enrolment_crops("alice", range(8))])
        assert not response.success and "database or disk is full; nothing was written" in response.message, \
            response.message
        assert gallery.listing() == {"alice": 1, "bob": 1} and node.returncode is None
        assert node.stop() == 0

        # The file system turns read-only (a file that is open for writing keeps it busy, so
        # the node is restarted on it): a clear refusal, not a crash.
        fs.remount_read_only()
        node, gallery, _ = reid_t.start(ros, path, prefix=fs.prefix)
        assert gallery.listing() == {"alice": 1, "bob": 1}, node.output()  # reads still work
        response = gallery.enroll_images("dave", reid_t.enrolment_crops("bob", (3,)))
        assert not response.success and "file is read-only; nothing was written" in response.message, \
            response.message
        assert gallery.listing() == {"alice": 1, "bob": 1} and node.returncode is None
        node.stop()
