"""Re-id gallery: persons and their feature vectors in one SQLite file.

Durability: WAL journal with ``synchronous=FULL``, so a call that returned has reached the
disk and survives a killed process or a power cut. Privacy: ``secure_delete`` zeroes deleted
rows in place and every deletion ends with a ``wal_checkpoint(TRUNCATE)``, so a forgotten
person's vectors, thumbnails and id linger in neither the database file nor its WAL.
Thumbnails are stored only when the gallery is opened with ``store_thumbnails=True``.
Access: a file the gallery creates is readable and writable by its owner only (0600); SQLite
creates its WAL and shared-memory side files with the database file's permissions, so they
are owner-only too. An existing file keeps the permissions it has.

Heights: each person may carry a height over the ground and its standard deviation (NULL =
unknown), for fusion_node's height rejection. A new estimate is combined with the stored one
by inverse-variance weighting. Schema version 1 files (without heights) gain the two columns
when opened writable; nothing stored is lost. :class:`HeightReader` reads the heights for a
process that only needs them, re-reading only after another connection committed.

Matching runs on an in-memory matrix of all vectors, sorted by person, rebuilt lazily after
own writes or when ``PRAGMA data_version`` shows that another connection has committed.
"""
from __future__ import annotations

import math
import os
import sqlite3
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

SCHEMA_VERSION = 2
# Plausible heights of a person [m] and the largest accepted standard deviation [m].
HEIGHT_RANGE_M = (0.3, 2.6)
MAX_HEIGHT_SIGMA_M = 1.0
# Waiting this long for another process's write lock or readers beats failing at once.
_BUSY_TIMEOUT_MS = 5000
_THUMBNAIL_MAGIC = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff")
_VECTOR_DTYPE = np.dtype("<f4")

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE persons (person_id TEXT PRIMARY KEY, created REAL NOT NULL,
                      height REAL, height_sigma REAL);  -- [m], NULL = unknown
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
# Schema version -> statements that bring a file of that version to the next one.
_MIGRATIONS = {
    1: ("ALTER TABLE persons ADD COLUMN height REAL", "ALTER TABLE persons ADD COLUMN height_sigma REAL"),
}

DistanceFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


class GalleryError(ValueError):
    """A gallery operation was refused; the message names the problem."""


class UnknownPersonError(GalleryError):
    """The person id is not in the gallery."""


@dataclass(frozen=True)
class Sample:
    """One stored descriptor of a person, with its thumbnail, time, source track and confirmation."""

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


def height_error(height, sigma) -> str | None:
    """Why (height, sigma) [m] is not a usable height estimate of a person, or None."""
    low, high = HEIGHT_RANGE_M
    for name, value in (("height", height), ("height_sigma", sigma)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not math.isfinite(value):
            return f"{name} must be a finite number of metres, got {value!r}"
    if not low <= height <= high:
        return f"height {height:g} m is not a person's height ({low:g}..{high:g} m)"
    if not 0 < sigma <= MAX_HEIGHT_SIGMA_M:
        return f"height_sigma {sigma:g} m must be > 0 and at most {MAX_HEIGHT_SIGMA_M:g} m"
    return None


def combine_heights(stored: tuple[float, float] | None, new: tuple[float, float]) -> tuple[float, float]:
    """Inverse-variance weighted mean of two independent estimates (height, sigma) [m]."""
    if stored is None:
        return float(new[0]), float(new[1])
    w1, w2 = stored[1] ** -2, new[1] ** -2
    return float((w1 * stored[0] + w2 * new[0]) / (w1 + w2)), float((w1 + w2) ** -0.5)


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


def _create_private(path: Path) -> None:
    """Create the gallery file owner-only.

    Create ``path`` empty and owner-only (0600) unless it exists; SQLite fills an empty file
    as a new database and gives its WAL and -shm files the database file's permissions.
    """
    try:
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
    except FileExistsError:
        pass
    except OSError as exc:
        raise GalleryError(f"gallery {path}: cannot create the file: {exc.strerror}") from None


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
                 store_thumbnails: bool, has_heights: bool = True):
        self._conn = conn
        self._lock = threading.RLock()
        self._cache: _MatchCache | None = None
        self.path = path
        self.model_id = model_id
        self.dim = dim
        self.store_thumbnails = store_thumbnails
        self._has_heights = has_heights  # False: a version 1 file opened read-only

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
        if not read_only:
            _create_private(path)
        uri = path.absolute().as_uri() + ("?mode=ro" if read_only else "?mode=rwc")
        try:
            conn = sqlite3.connect(uri, uri=True, isolation_level=None, check_same_thread=False,
                                   timeout=_BUSY_TIMEOUT_MS / 1000)
        except sqlite3.Error as exc:
            raise _describe(path, exc) from exc
        try:
            cls._configure(conn, path, read_only, max_bytes)
            version = cls._check_or_create_schema(conn, path, model_id, int(dim), read_only)
        except BaseException:
            conn.close()
            raise
        return cls(conn, path, model_id, int(dim), bool(store_thumbnails), has_heights=version >= 2)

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
    def _check_or_create_schema(conn, path, model_id, dim, read_only) -> int:
        """Create, migrate (unless ``read_only``) or check the schema; returns the file's version."""
        try:
            # IMMEDIATE: two processes creating or migrating the same file must not both do it.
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
                    return SCHEMA_VERSION
                if version != SCHEMA_VERSION and version not in _MIGRATIONS:
                    raise GalleryError(f"gallery {path}: schema version {version} found, "
                                       f"expected {SCHEMA_VERSION} (not a gallery of this version)")
                meta = dict(conn.execute("SELECT key, value FROM meta"))
                found = (meta.get("model_id"), meta.get("dim"))
                if found != (model_id, str(dim)):
                    raise GalleryError(f"gallery {path} was made for model_id {found[0]!r} dim {found[1]}, "
                                       f"expected model_id {model_id!r} dim {dim}")
                if version == SCHEMA_VERSION or read_only:
                    return version
                for old in range(version, SCHEMA_VERSION):
                    for statement in _MIGRATIONS[old]:
                        conn.execute(statement)
                conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                conn.execute("COMMIT")
                return SCHEMA_VERSION
            finally:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
        except sqlite3.Error as exc:
            raise _describe(path, exc) from exc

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
               confirmed: bool = True, height: tuple[float, float] | None = None) -> int:
        """Store samples of ``person_id`` (created if new); returns the number stored.

        ``thumbnails`` (PNG/JPEG bytes or None per vector) are dropped unless the gallery was
        opened with ``store_thumbnails``. Unconfirmed samples are subject to :meth:`expire`.
        ``height``: (height, sigma) [m] of the person, combined with a stored one, in the same
        transaction as the samples.
        """
        person_id = _check_person_id(person_id)
        self._check_height(height)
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
            conn.execute("INSERT OR IGNORE INTO persons (person_id, created) VALUES (?, ?)", (person_id, now))
            conn.executemany("INSERT INTO samples (person_id, vector, thumbnail, created, "
                             "source_track, confirmed) VALUES (?, ?, ?, ?, ?, ?)", rows)
            if height is not None:
                self._store_height(conn, person_id, height)
        return len(rows)

    def set_height(self, person_id: str, height: float, sigma: float) -> tuple[float, float]:
        """Combine a height with the stored height of an enrolled person.

        Combine (height, sigma) [m] with the stored height of an enrolled person; returns the
        stored (height, sigma) afterwards.
        """
        person_id = _check_person_id(person_id)
        self._check_height((height, sigma))
        with self._write() as conn:
            if not conn.execute("SELECT 1 FROM persons WHERE person_id = ?", (person_id,)).fetchone():
                raise UnknownPersonError(f"unknown person id {person_id!r}")
            return self._store_height(conn, person_id, (height, sigma))

    def _check_height(self, height):
        if height is None:
            return
        if not self._has_heights:
            raise GalleryError(f"gallery {self.path}: schema version 1 opened read-only has no heights")
        reason = height_error(*height) if len(height) == 2 else f"height: expected (height, sigma), got {height!r}"
        if reason:
            raise GalleryError(reason)

    @staticmethod
    def _store_height(conn, person_id: str, height) -> tuple[float, float]:
        stored = conn.execute("SELECT height, height_sigma FROM persons WHERE person_id = ?",
                              (person_id,)).fetchone()
        combined = combine_heights(None if stored[0] is None else stored, (float(height[0]), float(height[1])))
        conn.execute("UPDATE persons SET height = ?, height_sigma = ? WHERE person_id = ?", (*combined, person_id))
        return combined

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
        """Remove unconfirmed samples older than ``older_than_s`` seconds.

        Remove unconfirmed samples older than ``older_than_s`` seconds (and persons left
        without samples); returns samples removed.
        """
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

    def heights(self) -> dict[str, tuple[float, float]]:
        """person_id -> (height, sigma) [m] of every person whose height is known."""
        if not self._has_heights:
            return {}
        return {p: (h, s) for p, h, s in self._read(
            "SELECT person_id, height, height_sigma FROM persons WHERE height IS NOT NULL ORDER BY person_id")}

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
        """Close the database connection."""
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
                self._cache = None

    def __enter__(self) -> Gallery:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class HeightReader:
    """Reader of the persons' heights of a gallery file.

    The persons' heights of a gallery file, for a process that reads nothing else
    (fusion_node; no model id needed). :meth:`refresh` is cheap when nothing changed: one
    ``stat`` and one ``PRAGMA data_version`` on a kept read-only connection; the heights are
    read again only after another connection committed or the file was replaced.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.heights: dict[str, tuple[float, float]] = {}
        self._conn: sqlite3.Connection | None = None
        self._file_id = None
        self._data_version = None

    def refresh(self) -> dict[str, tuple[float, float]]:
        """Return the current heights.

        The current heights. Raises GalleryError naming the problem (no file yet, not a
        gallery, ...); the heights are then empty until the file is usable again.
        """
        try:
            st = os.stat(self.path)
        except OSError as exc:
            self._drop()
            raise GalleryError(f"gallery {self.path}: {exc.strerror}; no heights known") from None
        try:
            if (st.st_dev, st.st_ino) != self._file_id:
                self._drop()
                # Not thread-bound: one caller at a time, but on any of an executor's threads.
                self._conn = sqlite3.connect(self.path.absolute().as_uri() + "?mode=ro", uri=True,
                                             isolation_level=None, timeout=_BUSY_TIMEOUT_MS / 1000,
                                             check_same_thread=False)
                self._file_id = (st.st_dev, st.st_ino)
            version = self._conn.execute("PRAGMA data_version").fetchone()[0]
            if version != self._data_version:
                self.heights = self._load()
                self._data_version = version
        except sqlite3.Error as exc:
            self._drop()
            raise _describe(self.path, exc) from exc
        except GalleryError:
            self._drop()
            raise
        return self.heights

    def _load(self) -> dict[str, tuple[float, float]]:
        version = self._conn.execute("PRAGMA user_version").fetchone()[0]
        if version == 0 and not self._conn.execute("SELECT 1 FROM sqlite_master").fetchone():
            return {}  # created, schema not yet written
        if version == 1:
            return {}  # heights arrive with version 2 (the next writable open migrates)
        if version != SCHEMA_VERSION:
            raise GalleryError(f"gallery {self.path}: schema version {version} found, expected {SCHEMA_VERSION}")
        return {p: (h, s) for p, h, s in self._conn.execute(
            "SELECT person_id, height, height_sigma FROM persons WHERE height IS NOT NULL")}

    def _drop(self):
        if self._conn is not None:
            self._conn.close()
        self._conn, self._file_id, self._data_version = None, None, None
        self.heights = {}

    def close(self) -> None:
        """Close the read-only connection and forget the heights."""
        self._drop()
