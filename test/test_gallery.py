"""Gallery store: semantics, refusals, privacy of forget, crash safety, match speed."""
import json
import os
import random
import signal
import sqlite3
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from bifocal_reid_ros.bench.gallery import bench_match
from bifocal_reid_ros.reid.gallery import SCHEMA_VERSION, Gallery, GalleryError, HeightReader, UnknownPersonError

REPO = Path(__file__).resolve().parents[1]
DIM = 8
# `make faults` raises this; the default keeps the suite fast.
CRASH_CYCLES = int(os.environ.get("GALLERY_CRASH_CYCLES", "20"))
PNG = b"\x89PNG\r\n\x1a\n"


def sq_dist(q, s):
    return (q * q).sum(1)[:, None] + (s * s).sum(1)[None, :] - 2.0 * q @ s.T


def child_env():
    return {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}


@pytest.fixture
def gallery(tmp_path):
    with Gallery.open(tmp_path / "g.db", "lomo-xqda-v1", DIM) as g:
        yield g


def unit(i, dim=DIM):
    v = np.zeros(dim, np.float32)
    v[i] = 1.0
    return v


# -- semantics ------------------------------------------------------------------------------

def test_enroll_list_samples_and_reopen(tmp_path):
    path = tmp_path / "g.db"
    with Gallery.open(path, "m", DIM) as g:
        assert g.list() == []
        assert g.enroll("bob", np.stack([unit(0), unit(1)]), source_track=7) == 2
        assert g.enroll("alice", unit(2)) == 1
        assert g.enroll("bob", unit(3)[None], confirmed=False) == 1
        assert g.list() == [("alice", 1), ("bob", 3)]
    with Gallery.open(path, "m", DIM) as g:
        bob = g.samples("bob")
        assert [s.source_track for s in bob] == [7, 7, None]
        assert [s.confirmed for s in bob] == [True, True, False]
        np.testing.assert_array_equal(np.stack([s.vector for s in bob]),
                                      np.stack([unit(0), unit(1), unit(3)]))
        assert bob[0].vector.dtype == np.float32 and bob[0].thumbnail is None
        assert len({s.id for s in bob}) == 3


def test_forget_removes_person_and_returns_count(gallery):
    gallery.enroll("a", np.ones((3, DIM)))
    gallery.enroll("b", np.ones((1, DIM)))
    assert gallery.forget("a") == 3
    assert gallery.list() == [("b", 1)]
    with pytest.raises(GalleryError, match="unknown person id 'a'"):
        gallery.samples("a")
    with pytest.raises(GalleryError, match="unknown person id 'a'"):
        gallery.forget("a")


def test_sample_ids_are_not_reused_after_forget(gallery):
    gallery.enroll("a", np.ones((2, DIM)))
    old = {s.id for s in gallery.samples("a")}
    gallery.forget("a")
    gallery.enroll("a", np.ones((2, DIM)))
    assert not old & {s.id for s in gallery.samples("a")}


def test_match_uses_nearest_sample_per_person_and_ranks(gallery):
    gallery.enroll("far", np.stack([unit(0) * 10, unit(1) * 10]))
    gallery.enroll("near", np.stack([unit(2) * 5, unit(3)]))  # one sample close to unit(3)
    gallery.enroll("mid", unit(3) * 3)
    ranking = gallery.match(unit(3), sq_dist, top_k=5)
    assert [p for p, _ in ranking] == ["near", "mid", "far"]
    assert [d for _, d in ranking] == pytest.approx([0.0, 4.0, 101.0])
    assert gallery.match(unit(3), sq_dist, top_k=2) == ranking[:2]


def test_match_many_queries_and_distance_fn_contract(gallery):
    gallery.enroll("x", np.stack([unit(0), unit(1)]))
    gallery.enroll("y", unit(4))
    seen = []

    def recording(q, s):
        seen.append((q.shape, s.shape, q.dtype, s.dtype))
        return sq_dist(q, s)

    result = gallery.match(np.stack([unit(4), unit(1), unit(0)]), recording, top_k=1)
    assert [r[0][0] for r in result] == ["y", "x", "x"]
    assert seen == [((3, DIM), (3, DIM), np.float32, np.float32)]


def test_match_on_empty_gallery(gallery):
    assert gallery.match(unit(0), sq_dist, 3) == []
    assert gallery.match(np.ones((2, DIM)), sq_dist, 3) == [[], []]


def test_cache_follows_own_writes_and_other_connections(tmp_path):
    path = tmp_path / "g.db"
    with Gallery.open(path, "m", DIM) as reader, Gallery.open(path, "m", DIM) as writer:
        reader.enroll("a", unit(0))
        assert reader.match(unit(1), sq_dist, 5) == [("a", 2.0)]
        writer.enroll("b", unit(1))
        assert reader.match(unit(1), sq_dist, 5) == [("b", 0.0), ("a", 2.0)]
        writer.forget("b")
        assert reader.match(unit(1), sq_dist, 5) == [("a", 2.0)]
        reader.enroll("a", unit(1))
        assert reader.match(unit(1), sq_dist, 5) == [("a", 0.0)]


def test_distance_fn_cannot_alter_cached_vectors(gallery):
    gallery.enroll("a", unit(0))

    def vandal(q, s):
        s[:] = 0
        return sq_dist(q, s)

    with pytest.raises(ValueError):
        gallery.match(unit(0), vandal, 1)
    assert gallery.match(unit(0), sq_dist, 1) == [("a", 0.0)]


def test_thumbnails_stored_only_when_enabled(tmp_path):
    thumb = PNG + b"pixels"
    with Gallery.open(tmp_path / "off.db", "m", DIM) as g:
        g.enroll("a", unit(0), thumbnails=[thumb])
        assert g.samples("a")[0].thumbnail is None
    with Gallery.open(tmp_path / "on.db", "m", DIM, store_thumbnails=True) as g:
        g.enroll("a", np.stack([unit(0), unit(1)]), thumbnails=[thumb, None])
        assert [s.thumbnail for s in g.samples("a")] == [thumb, None]


def test_expire_removes_only_old_unconfirmed_samples(gallery):
    gallery.enroll("kept", unit(0))
    gallery.enroll("kept", unit(1), confirmed=False)
    gallery.enroll("transient", unit(2), confirmed=False)
    assert gallery.expire(3600) == 0
    assert gallery.expire(3600, now=time.time() + 7200) == 2
    assert gallery.list() == [("kept", 1)]
    assert gallery.samples("kept")[0].confirmed


# -- heights, old files, file modes ---------------------------------------------------------

# The layout of schema version 1 (before heights), written here statement by statement.
V1_SCHEMA = [
    "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
    "CREATE TABLE persons (person_id TEXT PRIMARY KEY, created REAL NOT NULL)",
    "CREATE TABLE samples (id INTEGER PRIMARY KEY AUTOINCREMENT, person_id TEXT NOT NULL "
    "REFERENCES persons(person_id) ON DELETE CASCADE, vector BLOB NOT NULL, thumbnail BLOB, "
    "created REAL NOT NULL, source_track INTEGER, confirmed INTEGER NOT NULL)",
    "CREATE INDEX samples_by_person ON samples(person_id)",
    "CREATE INDEX samples_by_age ON samples(confirmed, created)",
]


def write_v1_gallery(path):
    conn = sqlite3.connect(path)
    for statement in V1_SCHEMA:
        conn.execute(statement)
    conn.executemany("INSERT INTO meta VALUES (?, ?)", [("model_id", "m"), ("dim", str(DIM))])
    conn.execute("INSERT INTO persons VALUES ('bob', 100.0)")
    conn.executemany("INSERT INTO samples (person_id, vector, thumbnail, created, source_track, confirmed) "
                     "VALUES ('bob', ?, NULL, 100.0, ?, ?)",
                     [(unit(0).astype("<f4").tobytes(), 4, 1), (unit(5).astype("<f4").tobytes(), None, 0)])
    conn.execute("PRAGMA user_version = 1")
    conn.commit()
    conn.close()


def test_version_1_file_opens_keeps_its_samples_and_gains_heights(tmp_path):
    path = tmp_path / "old.db"
    write_v1_gallery(path)
    with Gallery.open(path, "m", DIM, read_only=True) as old:  # read-only: read as it is, no heights
        assert old.list() == [("bob", 2)] and old.heights() == {}
        with pytest.raises(GalleryError, match="version 1 opened read-only has no heights"):
            old.set_height("bob", 1.8, 0.02)
    with Gallery.open(path, "m", DIM) as g:
        bob = g.samples("bob")
        np.testing.assert_array_equal(np.stack([s.vector for s in bob]), np.stack([unit(0), unit(5)]))
        assert [(s.source_track, s.confirmed, s.created) for s in bob] == [(4, True, 100.0), (None, False, 100.0)]
        assert g.heights() == {}
        assert g.set_height("bob", 1.8, 0.02) == (1.8, 0.02)
        assert g.match(unit(5), sq_dist, 1) == [("bob", 0.0)]
    with sqlite3.connect(path) as conn:
        assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 2
        assert conn.execute("SELECT person_id, created, height, height_sigma FROM persons").fetchall() == \
            [("bob", 100.0, 1.8, 0.02)]


def test_heights_are_stored_combined_and_validated(gallery):
    assert gallery.enroll("bob", unit(0), height=(1.80, 0.04)) == 1
    assert gallery.enroll("alice", unit(1)) == 1
    assert gallery.heights() == {"bob": (1.80, 0.04)}
    # Inverse-variance weighting: weights 1/0.04^2 = 625 and 1/0.03^2 = 1111.1.
    h, s = gallery.set_height("bob", 1.70, 0.03)
    assert h == pytest.approx((625 * 1.80 + 1111.11 * 1.70) / 1736.11, abs=1e-4)
    assert s == pytest.approx(0.024, abs=1e-4)
    for height, sigma, message in [(0.2, 0.01, "not a person's height"), (2.7, 0.01, "not a person's height"),
                                   (1.7, 0.0, "must be > 0"), (1.7, -0.1, "must be > 0"),
                                   (1.7, 1.5, "at most 1"), (float("nan"), 0.1, "finite")]:
        with pytest.raises(GalleryError, match=message):
            gallery.set_height("alice", height, sigma)
        with pytest.raises(GalleryError, match=message):
            gallery.enroll("carol", unit(2), height=(height, sigma))
    with pytest.raises(UnknownPersonError, match="unknown person id 'dave'"):
        gallery.set_height("dave", 1.7, 0.02)
    assert [p for p, _ in gallery.list()] == ["alice", "bob"]  # refused enrolments stored nothing
    assert set(gallery.heights()) == {"bob"}
    gallery.forget("bob")
    assert gallery.heights() == {}


def test_height_reader_follows_other_connections_and_replaced_files(tmp_path):
    path = tmp_path / "g.db"
    reader = HeightReader(path)
    with pytest.raises(GalleryError, match="No such file"):
        reader.refresh()
    with Gallery.open(path, "m", DIM) as g:
        assert reader.refresh() == {}
        g.enroll("bob", unit(0), height=(1.8, 0.02))
        assert reader.refresh() == {"bob": (1.8, 0.02)}
        g.forget("bob")
        assert reader.refresh() == {}
    path.unlink()
    for side in ("-wal", "-shm"):
        Path(f"{path}{side}").unlink(missing_ok=True)
    write_v1_gallery(path)  # another file at the same path
    assert reader.refresh() == {}
    with Gallery.open(path, "m", DIM) as g:  # migrates
        g.set_height("bob", 1.6, 0.05)
    assert reader.refresh() == {"bob": (1.6, 0.05)}
    reader.close()


def test_gallery_and_side_files_are_owner_only(tmp_path):
    path = tmp_path / "g.db"
    old = os.umask(0)  # the permissions must not depend on the process's umask
    try:
        with Gallery.open(path, "m", DIM) as g:
            g.enroll("bob", unit(0))
            reader = HeightReader(path)
            reader.refresh()
            files = [path, Path(f"{path}-wal"), Path(f"{path}-shm")]
            assert all(f.exists() for f in files)
            modes = {f.name: stat.S_IMODE(f.stat().st_mode) for f in files}
            reader.close()
    finally:
        os.umask(old)
    assert modes == {"g.db": 0o600, "g.db-wal": 0o600, "g.db-shm": 0o600}


# -- refusals and bad input -----------------------------------------------------------------

def test_refuses_other_model_or_dim(tmp_path):
    path = tmp_path / "g.db"
    Gallery.open(path, "lomo-xqda-v1", 64).close()
    with pytest.raises(GalleryError,
                       match="made for model_id 'lomo-xqda-v1' dim 64, expected model_id 'gog-v2' dim 64"):
        Gallery.open(path, "gog-v2", 64)
    with pytest.raises(GalleryError, match="dim 64, expected model_id 'lomo-xqda-v1' dim 128"):
        Gallery.open(path, "lomo-xqda-v1", 128)


def test_refuses_other_schema_version_and_foreign_files(tmp_path):
    path = tmp_path / "g.db"
    Gallery.open(path, "m", DIM).close()
    with sqlite3.connect(path) as conn:
        conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    with pytest.raises(GalleryError, match=f"schema version {SCHEMA_VERSION + 1} found, expected {SCHEMA_VERSION}"):
        Gallery.open(path, "m", DIM)

    other = tmp_path / "other.db"
    with sqlite3.connect(other) as conn:
        conn.execute("CREATE TABLE t (x)")
    with pytest.raises(GalleryError, match="schema version 0 found"):
        Gallery.open(other, "m", DIM)

    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(GalleryError, match="not an SQLite database"):
        Gallery.open(junk, "m", DIM)


@pytest.mark.parametrize("kwargs, message", [
    (dict(model_id="", dim=8), "model_id"),
    (dict(model_id="m", dim=0), "dim must be a positive integer"),
    (dict(model_id="m", dim=8.0), "dim must be a positive integer"),
    (dict(model_id="m", dim=8, max_bytes=-1), "max_bytes"),
])
def test_open_rejects_bad_arguments(tmp_path, kwargs, message):
    with pytest.raises(GalleryError, match=message):
        Gallery.open(tmp_path / "g.db", **kwargs)


def test_open_rejects_missing_directory_and_missing_read_only_file(tmp_path):
    with pytest.raises(GalleryError, match="does not exist"):
        Gallery.open(tmp_path / "nowhere" / "g.db", "m", DIM)
    with pytest.raises(GalleryError, match="no such file"):
        Gallery.open(tmp_path / "g.db", "m", DIM, read_only=True)


@pytest.mark.parametrize("call, message", [
    (lambda g: g.enroll("", unit(0)), "person id must not be empty"),
    (lambda g: g.enroll("   ", unit(0)), "person id must not be empty"),
    (lambda g: g.enroll(42, unit(0)), "person id must be a string"),
    (lambda g: g.enroll("a", np.ones((2, DIM + 1))), rf"expected shape \(N, {DIM}\)"),
    (lambda g: g.enroll("a", np.ones((1, 2, DIM))), rf"expected shape \(N, {DIM}\)"),
    (lambda g: g.enroll("a", np.ones((0, DIM))), "no vectors"),
    (lambda g: g.enroll("a", np.array([[np.nan] * DIM])), "NaN"),
    (lambda g: g.enroll("a", np.full((1, DIM), 1e300)), "beyond float32"),
    (lambda g: g.enroll("a", np.array([["x"] * DIM])), "expected numbers"),
    (lambda g: g.enroll("a", unit(0), thumbnails=[b"GIF89a"]), "not PNG or JPEG"),
    (lambda g: g.enroll("a", unit(0), thumbnails=[PNG, PNG]), "2 given for 1 vectors"),
    (lambda g: g.enroll("a", unit(0), source_track="7"), "source_track"),
    (lambda g: g.forget("ghost"), "unknown person id 'ghost'"),
    (lambda g: g.samples("ghost"), "unknown person id 'ghost'"),
    (lambda g: g.match(np.ones(DIM + 1), sq_dist, 1), "query: expected shape"),
    (lambda g: g.match(np.full(DIM, np.nan), sq_dist, 1), "query: contains NaN"),
    (lambda g: g.match(unit(0), sq_dist, 0), "top_k"),
    (lambda g: g.match(unit(0), lambda q, s: np.zeros((1, 1)), 1),
     r"distance_fn returned shape \(1, 1\), expected \(1, 3\)"),
    (lambda g: g.match(unit(0), lambda q, s: np.full((len(q), len(s)), np.nan), 1), "distance_fn returned NaN"),
    (lambda g: g.expire(-1), "older_than_s"),
    (lambda g: g.expire(float("nan")), "older_than_s"),
])
def test_bad_input_is_refused_and_stores_nothing(gallery, call, message):
    gallery.enroll("kept", np.stack([unit(0), unit(1)]))
    gallery.enroll("also", unit(2))
    with pytest.raises(GalleryError, match=message):
        call(gallery)
    assert gallery.list() == [("also", 1), ("kept", 2)]


def test_closed_gallery_refuses_use(tmp_path):
    g = Gallery.open(tmp_path / "g.db", "m", DIM)
    g.close()
    g.close()
    with pytest.raises(GalleryError, match="closed"):
        g.list()


def test_read_only_open_refuses_writes_but_reads(tmp_path):
    path = tmp_path / "g.db"
    with Gallery.open(path, "m", DIM) as g:
        g.enroll("a", unit(0))
    with Gallery.open(path, "m", DIM, read_only=True) as g:
        for write in (lambda: g.enroll("b", unit(1)), lambda: g.forget("a"), lambda: g.expire(0)):
            with pytest.raises(GalleryError, match="read-only"):
                write()
        assert g.list() == [("a", 1)]
        assert g.match(unit(0), sq_dist, 1) == [("a", 0.0)]


def _use_write_protected(path):
    g = Gallery.open(path, "m", 4)
    try:
        g.enroll("b", np.ones(4))
        write = "stored"
    except GalleryError as exc:
        write = str(exc)
    return {"write": write, "list": g.list(),
            "match": g.match(np.ones(4), lambda q, s: np.abs(q[:, None] - s[None]).sum(-1), 1)}


def _as_unprivileged_user(fn, *args):
    """Run fn in a forked child as user nobody: root ignores file modes."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:
        try:
            os.setgid(65534)
            os.setuid(65534)
            result = {"ok": fn(*args)}
        except BaseException as exc:
            result = {"error": repr(exc)}
        os.write(write_end, json.dumps(result).encode())
        os._exit(0)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as pipe:
        data = pipe.read()
    os.waitpid(pid, 0)
    result = json.loads(data)
    assert "ok" in result, result
    return result["ok"]


def test_write_protected_file_refuses_writes_but_reads():
    with tempfile.TemporaryDirectory() as d:
        os.chmod(d, 0o777)  # the -shm file may be created; the database file may not be written
        path = Path(d) / "g.db"
        with Gallery.open(path, "m", 4) as g:
            g.enroll("a", np.ones(4))
        os.chmod(path, stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
        if os.geteuid() == 0:
            out = _as_unprivileged_user(_use_write_protected, path)
        else:
            out = json.loads(json.dumps(_use_write_protected(path)))  # same lists as via the pipe
    assert "read-only" in out["write"]
    assert out["list"] == [["a", 1]]
    assert out["match"] == [["a", 0.0]]


def test_full_store_refuses_whole_batch_and_stays_usable(tmp_path):
    dim = 256
    rng = np.random.default_rng(0)
    with Gallery.open(tmp_path / "g.db", "m", dim, max_bytes=128 * 1024) as g:
        stored = []
        with pytest.raises(GalleryError, match="database or disk is full; nothing was written"):
            for i in range(1000):
                batch = rng.random((20, dim), dtype=np.float32)
                g.enroll(f"p{i}", batch)
                stored.append((f"p{i}", batch))
        assert stored, "the cap was too small to store anything"
        assert g.list() == sorted((p, 20) for p, _ in stored)  # the failed batch left nothing
        p, batch = stored[-1]
        np.testing.assert_array_equal(np.stack([s.vector for s in g.samples(p)]), batch)
        assert g.match(batch[3], sq_dist, 1)[0][0] == p
        g.forget(stored[0][0])  # freed pages make room again
        g.enroll("after", batch[:5])
        assert ("after", 5) in g.list()


# -- privacy --------------------------------------------------------------------------------

def test_forget_leaves_no_bytes_in_database_or_wal(tmp_path):
    path = tmp_path / "g.db"
    dim = 128
    secret_vec = (np.arange(dim, dtype=np.float32) * 0.001 + 1234.5678).astype(np.float32)
    secret_thumb = PNG + b"SECRET-THUMBNAIL-PIXELS-" * 400  # spills over several pages
    secret_id = "zq-private-person-7731"
    rng = np.random.default_rng(1)
    with Gallery.open(path, "m", dim, store_thumbnails=True) as g:
        # Enough other people that the tables and index span several levels of pages.
        for i in range(150):
            g.enroll(f"other-{i:03d}", rng.random((3, dim), dtype=np.float32),
                     thumbnails=[PNG + rng.bytes(300)] * 3)
        g.enroll(secret_id, secret_vec, thumbnails=[secret_thumb])
    wal = Path(str(path) + "-wal")
    assert not wal.exists()  # closing checkpointed the first secret sample into the file
    with Gallery.open(path, "m", dim, store_thumbnails=True) as g:
        g.enroll(secret_id, secret_vec[::-1])
        g.enroll("later", rng.random((2, dim), dtype=np.float32))
        assert secret_vec.tobytes() in path.read_bytes() and b"SECRET-THUMB" in path.read_bytes()
        assert secret_vec[::-1].tobytes() in wal.read_bytes()
        traces = [secret_vec.tobytes(), secret_vec[::-1].tobytes(), b"SECRET-THUMB", secret_id.encode()]

        assert g.forget(secret_id) == 2
        after = b"".join(p.read_bytes() for p in tmp_path.iterdir() if p.name.startswith("g.db"))
        assert [t for t in traces if t in after] == []
        assert wal.stat().st_size == 0
        assert len(g.list()) == 151
    with sqlite3.connect(path) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


# -- crash safety ---------------------------------------------------------------------------

CRASH_CHILD = """
import sys
import numpy as np
from bifocal_reid_ros.bench.gallery import bench_match
from bifocal_reid_ros.reid.gallery import Gallery
path, first = sys.argv[1], int(sys.argv[2])
g = Gallery.open(path, "crash-model", 16, store_thumbnails=True)
print("ready", flush=True)
i = first
while True:
    # The value i is both the sample tag and its content, so a torn write would show.
    g.enroll(f"p{i % 7}", np.full((3, 16), i, np.float32), thumbnails=[b"\\x89PNG\\r\\n\\x1a\\n" + bytes(200)] * 3,
             source_track=i)
    print("e", i, flush=True)
    if i % 5 == 0:
        g.enroll("transient", np.full((2, 16), i, np.float32), source_track=i)
        g.forget("transient")
        print("f", i, flush=True)
    i += 1
"""


def test_acknowledged_enrolls_survive_sigkill(tmp_path):
    path = tmp_path / "crash.db"
    seed = random.randrange(1 << 30)
    rng = random.Random(seed)
    acknowledged = set()
    for cycle in range(CRASH_CYCLES):
        child = subprocess.Popen([sys.executable, "-c", CRASH_CHILD, str(path), str(cycle * 1_000_000)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=child_env())
        assert child.stdout.readline() == b"ready\n", child.stderr.read().decode()
        time.sleep(rng.uniform(0.0, 0.15))
        child.send_signal(signal.SIGKILL)
        out, _ = child.communicate(timeout=30)
        # Only complete lines were acknowledged; a line cut by the kill was not.
        lines = [line.split() for line in out.decode().split("\n")[:-1]]
        enrolled = [int(n) for tag, n in lines if tag == "e"]
        forgotten = [int(n) for tag, n in lines if tag == "f"]
        acknowledged.update(enrolled)

        with sqlite3.connect(path) as conn:
            assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok", f"seed {seed}"
            assert conn.execute("PRAGMA foreign_key_check").fetchall() == []
        with Gallery.open(path, "crash-model", 16) as g:
            tags = {}
            for person, _ in g.list():
                for s in g.samples(person):
                    assert (s.vector == s.source_track).all(), f"torn sample {s.id}, seed {seed}"
                    tags.setdefault((person, s.source_track), 0)
                    tags[(person, s.source_track)] += 1
            assert all(tags.get((f"p{i % 7}", i)) == 3 for i in acknowledged), f"lost sample, seed {seed}"
            assert all(n in (2, 3) for n in tags.values())
            if forgotten:
                assert not any(p == "transient" and t <= forgotten[-1] for p, t in tags), f"seed {seed}"
    assert len(acknowledged) > CRASH_CYCLES  # the kills landed mid-loop, not before it


# -- speed ----------------------------------------------------------------------------------

def test_match_100k_samples_is_fast(tmp_path):
    dim, persons, per_person = 128, 1000, 100
    rng = np.random.default_rng(2)
    with Gallery.open(tmp_path / "g.db", "m", dim) as g:
        for p in range(persons):
            g.enroll(f"p{p:04d}", rng.random((per_person, dim), dtype=np.float32))
        probe = g.samples("p0421")[17].vector + 0.001
        g.match(probe, sq_dist, 10)  # builds the cache
        start = time.perf_counter()
        ranking = g.match(probe, sq_dist, 10)
        elapsed = time.perf_counter() - start
    assert ranking[0][0] == "p0421" and len(ranking) == 10
    assert elapsed < 0.5, f"match over 100 000 samples took {elapsed:.3f} s"


def test_bench_reports_every_size_and_dim():
    result = bench_match(n=300, dims=(4, 8), repeats=2, samples_per_person=7)
    assert set(result) == {"dim4_n300", "dim8_n300"}
    assert result["dim8_n300"]["persons"] == 43
    assert all(r["match_ms"] >= r["match_ms_min"] > 0 and r["distance_ms"] > 0 for r in result.values())
