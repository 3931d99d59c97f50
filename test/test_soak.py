"""The soak's verdict (ROS-free): warm-up, transient peaks, leaks, fds, latency, /dev/shm."""
import os
import tempfile
from pathlib import Path

import pytest

from bifocal_reid_ros.reliability.procstats import shm_domain, shm_in_use
from bifocal_reid_ros.reliability.soak import MEMORY_LIMIT, input_latencies, judge

WARMUP_S = 60.0


def samples(rss_of_t, fds=23, every=5.0, until=600.0):
    return [{"t": t, "nodes": {"reid": {"rss_kib": rss_of_t(t), "fds": fds}}}
            for t in (every * k for k in range(1, int(until / every) + 1))]


def latencies(value=0.08, until=600.0):
    return [(t, value) for t in range(1, int(until))]


def test_growth_during_warm_up_is_not_judged():
    verdict = judge(samples(lambda t: 180_000 + 400 * min(t, WARMUP_S)), latencies(), WARMUP_S, [])
    assert verdict["failures"] == []
    assert verdict["nodes"]["reid"]["rss_growth"] == 0.0


def test_a_frame_in_flight_at_the_last_sample_is_no_growth():
    # A 20 MB peak (a 7 MB image and its copies) caught by single samples, the last among them.
    peak = {300.0, 450.0, 600.0}
    verdict = judge(samples(lambda t: 205_000 + (20_000 if t in peak else 0)), latencies(), WARMUP_S, [])
    assert verdict["failures"] == []
    assert verdict["nodes"]["reid"]["rss_kib_peak"] == 225_000


def test_a_steady_leak_fails():
    # 1 % a minute after the warm-up: the medians of the first and last quarter are ~6.8 min apart.
    leak = judge(samples(lambda t: int(200_000 * (1 + 0.01 * max(t - WARMUP_S, 0) / 60))), latencies(),
                 WARMUP_S, [])
    assert leak["nodes"]["reid"]["rss_growth"] > MEMORY_LIMIT
    assert any(f.startswith("reid: RSS grew") for f in leak["failures"])
    assert any(f.startswith("graph RSS grew") for f in leak["failures"])


def test_fd_growth_latency_rise_and_left_segments_fail():
    fds = judge([{"t": t, "nodes": {"reid": {"rss_kib": 1000, "fds": 23 + int(t // 60)}}} for t in range(65, 600, 5)],
                latencies(), WARMUP_S, [])
    assert any("open fds" in f for f in fds["failures"])
    slow = judge(samples(lambda t: 1000), [(t, 0.05 + t / 1000) for t in range(1, 600)], WARMUP_S, [])
    assert any(f.startswith("latency rose") for f in slow["failures"])
    left = judge(samples(lambda t: 1000), latencies(), WARMUP_S, ["fastrtps_0123", "fastrtps_0123_el"])
    assert left["failures"] == ["2 Fast DDS entries left in /dev/shm: fastrtps_0123, fastrtps_0123_el"]


def test_shm_in_use_sees_an_open_file():
    shm = Path("/dev/shm")
    if not shm.is_dir():
        pytest.skip("no /dev/shm on this system")
    with tempfile.NamedTemporaryFile(dir=shm, prefix="soak_test_") as held:
        assert Path(held.name).name in shm_in_use()
    assert os.path.basename(held.name) not in shm_in_use()


def test_port_segments_are_attributed_to_their_domain():
    # RTPS: participant p of domain d uses unicast ports 7410 + 250 d + 2 p (metatraffic) and +1 (user).
    assert shm_domain("fastrtps_port7410") == 0
    assert shm_domain("fastrtps_port26911") == 78
    assert shm_domain("sem.fastrtps_port27413_mutex") == 80
    assert shm_domain("fastdds_port12171") == 19
    assert shm_domain("fastrtps_3f2a9c0d1e4b5a6c") is None  # a data segment: no domain in its name
    assert shm_domain("fastrtps_port7000_el") is None  # below the domain mapping: counted by the soak


def test_latency_is_output_arrival_minus_the_arrival_of_the_input_with_its_stamp():
    inputs = [(100.0, 5.0, 1), (100.5, 5.5, 1), (101.0, 6.0, 1)]
    outputs = [(100.25, 5.0, 1), (101.5, 6.0, 1), (102.0, 7.0, 1)]  # stamp 7.0: its input was not seen
    assert input_latencies(inputs, outputs, t0=100.0) == [(0.25, 0.25), (1.5, 0.5)]
