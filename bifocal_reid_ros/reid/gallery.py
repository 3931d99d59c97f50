"""Re-id gallery: persons and their feature vectors in one SQLite file.

Durability: WAL journal with ``synchronous=FULL``, so a call that returned has reached the
disk and survives a killed process or a power cut. Privacy: ``secure_delete`` zeroes deleted
rows in place and every deletion ends with a ``wal_checkpoint(TRUNCATE)``, so a forgotten
person's vectors, thumbnails and id linger in neither the database file nor its WAL.
Thumbnails are stored only when the gallery is opened with ``store_thumbnails=True``.

Matching runs on an in-memory matrix of all vectors, sorted by person, rebuilt lazily after
own writes or when ``PRAGMA data_version`` shows that another connection has committed.
"""
from __future__ import annotations

import math
import sqlite3
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

SCHEMA_VERSION = 1
# Waiting this long for another process's write lock or readers beats failing at once.
_BUSY_TIMEOUT_MS = 5000
_THUMBNAIL_MAGIC = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff")
_VECTOR_DTYPE = np.dtype("<f4")

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE persons (person_id TEXT PRIMARY KEY, created REAL NOT NULL);
CREATE TABLE samples (
    id INTEGER PRIMARY KEY AUTOINCREMENT,  -- never reused: an id names one sample forever
    person_id TEXT NOT NULL REFERENCES persons(person_id) ON DELETE CASCADE,
    vector BLOB NOT NULL,
    thumbnail BLOB,
    created REAL NOT NULL,
    source_track INTEGER,
    confirmed INTEGER NOT NULL
);
CREATE INDEX samples_by_person ON samples(person_id);
CREATE INDEX samples_by_age ON samples(confirmed, created);
"""

DistanceFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


class GalleryError(ValueError):
    """A gallery operation was refused; the message names the problem."""


class UnknownPersonError(GalleryError):
    """The person id is not in the gallery."""


@dataclass(frozen=True)
class Sample:
    id: int
    person_id: str
    vector: np.ndarray
    thumbnail: bytes | None
    created: float
    source_track: int | None
    confirmed: bool


@dataclass(frozen=True)
class _MatchCache:
    data_version: int
    person_ids: tuple[str, ...]
    starts: np.ndarray  # first row of each person in vectors
    vectors: np.ndarray  # (S, dim) float32, rows grouped by person


def _check_person_id(person_id) -> str:
    if not isinstance(person_id, str):
        raise GalleryError(f"person id must be a string, got {type(person_id).__name__}")
    if not person_id.strip():
        raise GalleryError(f"person id must not be empty, got {person_id!r}")
    return person_id


def _as_matrix(name: str, array, dim: int) -> np.ndarray:
    """(dim,) or (N, dim) finite numbers -> (N, dim) contiguous little-endian float32."""
    array = np.asarray(array)
    if array.dtype.kind not in "fiu":
        raise GalleryError(f"{name}: expected numbers, got dtype {array.dtype}")
    if array.ndim == 1:
        array = array[np.newaxis]
    if array.ndim != 2 or array.shape[1] != dim:
        raise GalleryError(f"{name}: expected shape (N, {dim}) or ({dim},), got {array.shape}")
    if array.shape[0] == 0:
        raise GalleryError(f"{name}: no vectors given")
    with np.errstate(over="ignore"):  # overflow becomes inf, refused just below
        matrix = np.ascontiguousarray(array, dtype=_VECTOR_DTYPE)
    if not np.isfinite(matrix).all():
        raise GalleryError(f"{name}: contains NaN or infinity (or values beyond float32)")
    return matrix


def _check_thumbnails(thumbnails, count: int) -> list[bytes | None]:
    thumbnails = list(thumbnails)
    if len(thumbnails) != count:
        raise GalleryError(f"thumbnails: {len(thumbnails)} given for {count} vectors")
    for i, thumb in enumerate(thumbnails):
        if thumb is None:
            continue
        if not isinstance(thumb, (bytes, bytearray, memoryview)):
            raise GalleryError(f"thumbnails[{i}]: expected PNG/JPEG bytes, got {type(thumb).__name__}")
        if not bytes(thumb[:8]).startswith(_THUMBNAIL_MAGIC):
            raise GalleryError(f"thumbnails[{i}]: not PNG or JPEG data")
    return [None if t is None else bytes(t) for t in thumbnails]


def _describe(path: Path, exc: sqlite3.Error) -> GalleryError:
    text = str(exc)
    if "disk is full" in text:
        return GalleryError(f"gallery {path}: database or disk is full; nothing was written")
    if "readonly" in text or "read-only" in text:
        return GalleryError(f"gallery {path}: file is read-only; nothing was written")
    if "locked" in text or "busy" in text:
        return GalleryError(f"gallery {path}: locked by another connection ({text})")
    if "not a database" in text:
        return GalleryError(f"gallery {path}: not an SQLite database")
    return GalleryError(f"gallery {path}: {text}")


class Gallery:
    """Open with :meth:`Gallery.open`. Safe to share between threads of one process."""

    def __init__(self, conn: sqlite3.Connection, path: Path, model_id: str, dim: int,
                 store_thumbnails: bool):
        self._conn = conn
        self._lock = threading.RLock()
        self._cache: _MatchCache | None = None
        self.path = path
        self.model_id = model_id
        self.dim = dim
        self.store_thumbnails = store_thumbnails

    @classmethod
    def open(cls, path, model_id: str, dim: int, store_thumbnails: bool = False, *,
             read_only: bool = False, max_bytes: int | None = None) -> Gallery:
        """Open the gallery file at ``path``, creating it unless ``read_only``.

        Refuses a file made for another ``model_id``, ``dim`` or schema version.
        ``max_bytes`` caps the file size; a write beyond it fails like a full disk.
        """
        path = Path(path)
        if not isinstance(model_id, str) or not model_id.strip():
            raise GalleryError(f"model_id must be a non-empty string, got {model_id!r}")
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim <= 0:
            raise GalleryError(f"dim must be a positive integer, got {dim!r}")
        if max_bytes is not None and (isinstance(max_bytes, bool) or not isinstance(max_bytes, int)
                                      or max_bytes <= 0):
            raise GalleryError(f"max_bytes must be a positive integer or None, got {max_bytes!r}")
        if read_only and not path.is_file():
            raise GalleryError(f"gallery {path}: no such file to open read-only")
        if not path.parent.is_dir():
            raise GalleryError(f"gallery {path}: directory {path.parent} does not exist")
        uri = path.absolute().as_uri() + ("?mode=ro" if read_only else "?mode=rwc")
        try:
            conn = sqlite3.connect(uri, uri=True, isolation_level=None, check_same_thread=False,
                                   timeout=_BUSY_TIMEOUT_MS / 1000)
        except sqlite3.Error as exc:
            raise _describe(path, exc) from exc
        try:
            cls._configure(conn, path, read_only, max_bytes)
            cls._check_or_create_schema(conn, path, model_id, int(dim), read_only)
        except BaseException:
            conn.close()
            raise
        return cls(conn, path, model_id, int(dim), bool(store_thumbnails))

    @staticmethod
    def _configure(conn, path, read_only, max_bytes):
        try:
            conn.execute(f"PRAGMA busy_timeout = {_BUSY_TIMEOUT_MS}")
            if read_only:
                mode = conn.execute("PRAGMA journal_mode").fetchone()[0]
            else:
                mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            conn.execute("PRAGMA synchronous = FULL")
            conn.execute("PRAGMA secure_delete = ON")
            conn.execute("PRAGMA foreign_keys = ON")
            if max_bytes is not None:
                page_size = conn.execute("PRAGMA page_size").fetchone()[0]
                conn.execute(f"PRAGMA max_page_count = {max(1, max_bytes // page_size)}")
        except sqlite3.Error as exc:
            raise _describe(path, exc) from exc
        if not read_only and mode.lower() != "wal":
            raise GalleryError(f"gallery {path}: cannot switch to WAL journal (got {mode!r})")

    @staticmethod
    def _check_or_create_schema(conn, path, model_id, dim, read_only):
        try:
            # IMMEDIATE: two processes creating the same new file must not both create it.
            conn.execute("BEGIN" if read_only else "BEGIN IMMEDIATE")
            try:
                version = conn.execute("PRAGMA user_version").fetchone()[0]
                tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
                if version == 0 and not tables and not read_only:
                    for statement in _SCHEMA.split(";"):
                        if statement.strip():
                            conn.execute(statement)
                    conn.executemany("INSERT INTO meta VALUES (?, ?)",
                                     [("model_id", model_id), ("dim", str(dim))])
                    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                    conn.execute("COMMIT")
                    return
                if version != SCHEMA_VERSION:
                    raise GalleryError(f"gallery {path}: schema version {version} found, "
                                       f"expected {SCHEMA_VERSION} (not a gallery of this version)")
                meta = dict(conn.execute("SELECT key, value FROM meta"))
            finally:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
        except sqlite3.Error as exc:
            raise _describe(path, exc) from exc
        found = (meta.get("model_id"), meta.get("dim"))
        if found != (model_id, str(dim)):
            raise GalleryError(f"gallery {path} was made for model_id {found[0]!r} dim {found[1]}, "
                               f"expected model_id {model_id!r} dim {dim}")

    # -- writes ---------------------------------------------------------------------------

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One IMMEDIATE transaction: committed entirely or not at all."""
        with self._lock:
            conn = self._require_open()
            try:
                conn.execute("BEGIN IMMEDIATE")
                yield conn
                conn.execute("COMMIT")
            except sqlite3.Error as exc:
                self._rollback()
                raise _describe(self.path, exc) from exc
            except BaseException:
                self._rollback()
                raise
            finally:
                self._cache = None

    def _rollback(self):
        # SQLite may already have rolled back by itself (e.g. on a full disk).
        if self._conn.in_transaction:
            self._conn.execute("ROLLBACK")

    def _scrub(self):
        """Move the WAL into the file and truncate it, so deleted bytes are gone from both."""
        try:
            busy = self._conn.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()[0]
        except sqlite3.Error as exc:
            raise _describe(self.path, exc) from exc
        if busy:
            raise GalleryError(f"gallery {self.path}: data removed, but another connection kept "
                               "reading so old pages stay in the WAL until the next checkpoint")

    def enroll(self, person_id: str, vectors, thumbnails=None, source_track: int | None = None,
               confirmed: bool = True) -> int:
        """Store samples of ``person_id`` (created if new); returns the number stored.

        ``thumbnails`` (PNG/JPEG bytes or None per vector) are dropped unless the gallery was
        opened with ``store_thumbnails``. Unconfirmed samples are subject to :meth:`expire`.
        """
        person_id = _check_person_id(person_id)
        matrix = _as_matrix("vectors", vectors, self.dim)
        thumbs = [None] * len(matrix) if thumbnails is None else _check_thumbnails(thumbnails, len(matrix))
        if not self.store_thumbnails:
            thumbs = [None] * len(matrix)
        if source_track is not None and (isinstance(source_track, bool)
                                         or not isinstance(source_track, (int, np.integer))):
            raise GalleryError(f"source_track must be an integer or None, got {source_track!r}")
        track = None if source_track is None else int(source_track)
        now = time.time()
        rows = [(person_id, row.tobytes(), thumb, now, track, int(bool(confirmed)))
                for row, thumb in zip(matrix, thumbs)]
        with self._write() as conn:
            conn.execute("INSERT OR IGNORE INTO persons VALUES (?, ?)", (person_id, now))
            conn.executemany("INSERT INTO samples (person_id, vector, thumbnail, created, "
                             "source_track, confirmed) VALUES (?, ?, ?, ?, ?, ?)", rows)
        return len(rows)

    def forget(self, person_id: str) -> int:
        """Remove the person and all its samples, leaving no trace; returns samples removed."""
        person_id = _check_person_id(person_id)
        with self._write() as conn:
            removed = conn.execute("SELECT COUNT(*) FROM samples WHERE person_id = ?",
                                   (person_id,)).fetchone()[0]
            if conn.execute("DELETE FROM persons WHERE person_id = ?", (person_id,)).rowcount == 0:
                raise UnknownPersonError(f"unknown person id {person_id!r}")
        with self._lock:
            self._scrub()
        return removed

    def expire(self, older_than_s: float, now: float | None = None) -> int:
        """Remove unconfirmed samples older than ``older_than_s`` seconds (and persons left
        without samples); returns samples removed."""
        if isinstance(older_than_s, bool) or not isinstance(older_than_s, (int, float, np.number)) \
                or not math.isfinite(older_than_s) or older_than_s < 0:
            raise GalleryError(f"older_than_s must be a finite number >= 0, got {older_than_s!r}")
        cutoff = (time.time() if now is None else float(now)) - float(older_than_s)
        with self._write() as conn:
            removed = conn.execute("DELETE FROM samples WHERE confirmed = 0 AND created < ?",
                                   (cutoff,)).rowcount
            conn.execute("DELETE FROM persons WHERE person_id NOT IN "
                         "(SELECT DISTINCT person_id FROM samples)")
        if removed:
            with self._lock:
                self._scrub()
        return removed

    # -- reads ----------------------------------------------------------------------------

    def _read(self, sql: str, params=()) -> list[tuple]:
        with self._lock:
            try:
                return self._require_open().execute(sql, params).fetchall()
            except sqlite3.Error as exc:
                raise _describe(self.path, exc) from exc

    def list(self) -> list[tuple[str, int]]:
        """(person_id, number of samples) for every person, sorted by person id."""
        return self._read("SELECT p.person_id, COUNT(s.id) FROM persons p "
                          "LEFT JOIN samples s ON s.person_id = p.person_id "
                          "GROUP BY p.person_id ORDER BY p.person_id")

    def samples(self, person_id: str) -> list[Sample]:
        """All samples of a person, oldest first."""
        person_id = _check_person_id(person_id)
        rows = self._read("SELECT id, vector, thumbnail, created, source_track, confirmed "
                          "FROM samples WHERE person_id = ? ORDER BY id", (person_id,))
        if not rows and not self._read("SELECT 1 FROM persons WHERE person_id = ?", (person_id,)):
            raise GalleryError(f"unknown person id {person_id!r}")
        return [Sample(id=r[0], person_id=person_id,
                       vector=np.frombuffer(r[1], dtype=_VECTOR_DTYPE).astype(np.float32),
                       thumbnail=r[2], created=r[3], source_track=r[4], confirmed=bool(r[5]))
                for r in rows]

    def _match_cache(self) -> _MatchCache:
        conn = self._require_open()
        # data_version changes only on other connections' commits; own writes reset the cache.
        version = conn.execute("PRAGMA data_version").fetchone()[0]
        if self._cache is not None and self._cache.data_version == version:
            return self._cache
        conn.execute("BEGIN")  # one snapshot for counts and vectors
        try:
            counts = conn.execute("SELECT person_id, COUNT(*) FROM samples "
                                  "GROUP BY person_id ORDER BY person_id").fetchall()
            blob = b"".join(r[0] for r in conn.execute(
                "SELECT vector FROM samples ORDER BY person_id, id"))
        finally:
            conn.execute("COMMIT")
        vectors = np.frombuffer(blob, dtype=_VECTOR_DTYPE).reshape(-1, self.dim).astype(np.float32)
        vectors.setflags(write=False)  # a distance_fn must not alter the cache
        sizes = np.array([c for _, c in counts], dtype=np.int64)
        starts = np.concatenate(([0], np.cumsum(sizes)[:-1])) if len(sizes) else sizes
        self._cache = _MatchCache(version, tuple(p for p, _ in counts), starts, vectors)
        return self._cache

    def match(self, query, distance_fn: DistanceFn, top_k: int = 5):
        """Rank persons by their nearest sample to each query vector.

        ``distance_fn(queries (Q, dim), samples (S, dim)) -> (Q, S)`` distances. Returns, for a
        (dim,) query, a list of up to ``top_k`` (person_id, distance) sorted nearest first; for a
        (Q, dim) query, one such list per query row.
        """
        single = np.ndim(query) == 1
        queries = _as_matrix("query", query, self.dim)
        if isinstance(top_k, bool) or not isinstance(top_k, (int, np.integer)) or top_k < 1:
            raise GalleryError(f"top_k must be a positive integer, got {top_k!r}")
        with self._lock:
            try:
                cache = self._match_cache()
            except sqlite3.Error as exc:
                raise _describe(self.path, exc) from exc
        if not cache.person_ids:
            return [] if single else [[] for _ in queries]
        dist = np.asarray(distance_fn(queries, cache.vectors))
        expected = (len(queries), len(cache.vectors))
        if dist.shape != expected:
            raise GalleryError(f"distance_fn returned shape {dist.shape}, expected {expected}")
        if np.isnan(dist).any():
            raise GalleryError("distance_fn returned NaN")
        per_person = np.minimum.reduceat(dist, cache.starts, axis=1)
        k = min(int(top_k), per_person.shape[1])
        nearest = np.argpartition(per_person, k - 1, axis=1)[:, :k]
        nearest_dist = np.take_along_axis(per_person, nearest, axis=1)
        order = np.argsort(nearest_dist, axis=1, kind="stable")
        nearest = np.take_along_axis(nearest, order, axis=1)
        nearest_dist = np.take_along_axis(nearest_dist, order, axis=1)
        ranked = [[(cache.person_ids[i], float(d)) for i, d in zip(idx, ds)]
                  for idx, ds in zip(nearest, nearest_dist)]
        return ranked[0] if single else ranked

    # -- lifetime -------------------------------------------------------------------------

    def _require_open(self) -> sqlite3.Connection:
        if self._conn is None:
            raise GalleryError(f"gallery {self.path} is closed")
        return self._conn

    def close(self) -> None:
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
                self._cache = None

    def __enter__(self) -> Gallery:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
