"""Enrolment rules, without ROS: requests, heights and the samples of live tracks.

An enrolment takes crops given as images, or collects them from a live track: one sample per
following frame until ``num_samples`` or the request's timeout. ``Enrolments`` holds the
live-track collections of one reid node: which tracks a frame must be described for, which
collections a frame completes, the tracks' stereo heights, and the forget rule (forgetting a
person cancels its collections still running, which would otherwise store it again).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bifocal_reid_ros.reid.gallery import combine_heights, height_error


class EnrolmentError(ValueError):
    """A live-track enrolment that stores nothing; the message says why."""


def enroll_height(height: float, sigma: float) -> tuple[tuple[float, float] | None, str | None]:
    """Check an enrolment request's (height, height_sigma).

    Returns ((height, sigma) or None when not given, the reason it is refused or None). A height
    of 0 or NaN means not given.
    """
    if height == 0 or math.isnan(height):
        if sigma == 0 or math.isnan(sigma):
            return None, None
        return None, f"height_sigma {sigma:g} m given without a height"
    reason = height_error(height, sigma)
    return (None, reason) if reason else ((float(height), float(sigma)), None)


def enroll_request_error(person_id: str, track_id: int | None, num_samples: int, timeout_s: float,
                         num_images: int, max_images: int, height_given: bool = False) -> str | None:
    """Why an enrolment request is malformed, or None; ``track_id`` None: no live track.

    Images and a live track exclude each other; neither, with a height, sets the height of an
    enrolled person.
    """
    if not person_id.strip():
        return f"person_id must not be empty, got {person_id!r}"
    if track_id is None:
        if num_images == 0 and not height_given:
            return "give images or a live track_id (>= 0); got neither"
        if num_images > max_images:
            return f"{num_images} images exceed max_enroll_images {max_images}"
        return None
    if track_id < 0:
        return f"track_id must be >= 0 or TRACK_NONE (use images), got {track_id}"
    if num_images:
        return f"give images or a live track_id, not both (track_id {track_id}, {num_images} images)"
    if not 1 <= num_samples <= max_images:
        return f"num_samples must be in [1, max_enroll_images = {max_images}], got {num_samples}"
    if not (math.isfinite(timeout_s) and timeout_s > 0):
        return f"timeout_s must be a positive number of seconds, got {timeout_s}"
    return None


@dataclass(frozen=True)
class TrackSamples:
    """What a finished live-track enrolment stores."""

    descriptors: np.ndarray           # (n, dim)
    thumbnails: list                  # bytes or None per sample
    source: str                       # how they were collected, for the reply
    height: tuple[float, float] | None


class TrackCollection:
    """Samples of one live track gathered for an enrolment: at most one per frame."""

    def __init__(self, person_id: str, track_id: int, num_samples: int):
        """Collect up to ``num_samples`` of ``track_id`` for ``person_id``."""
        self.person_id = person_id
        self.track_id, self.num_samples = int(track_id), int(num_samples)
        self.descriptors: list[np.ndarray] = []
        self.thumbnails: list[bytes | None] = []
        self.cancelled = False
        self.timed_out = False
        self.height = None  # (height, sigma, measurements): the track's latest filtered stereo height
        self._frames: set = set()

    def cancel(self) -> None:
        """Drop what was gathered (the person was forgotten meanwhile) and take nothing more."""
        self.cancelled = True
        self.descriptors.clear()
        self.thumbnails.clear()
        self.height = None

    def time_out(self) -> None:
        """Take nothing more: the request's time is up; what was gathered is kept."""
        self.timed_out = True

    def add_height(self, height: float, sigma: float, measurements: int) -> None:
        """Keep the track's filtered height as height_node publishes it.

        The latest one is kept, as the per-track filter has combined every earlier measurement into it.
        """
        if not self.finished:
            self.height = (float(height), float(sigma), int(measurements))

    @property
    def done(self) -> bool:
        """Whether all ``num_samples`` were gathered."""
        return len(self.descriptors) >= self.num_samples

    @property
    def finished(self) -> bool:
        """Whether the collection takes nothing more (done, cancelled or timed out)."""
        return self.done or self.cancelled or self.timed_out

    def add(self, frame_key, descriptor: np.ndarray, thumbnail: bytes | None = None) -> bool:
        """Take the track's sample of frame ``frame_key`` unless finished or already sampled; return done."""
        if not self.finished and frame_key not in self._frames:
            self._frames.add(frame_key)
            self.descriptors.append(np.asarray(descriptor, dtype=np.float32))
            self.thumbnails.append(thumbnail)
        return self.done

    def samples(self, given_height: tuple[float, float] | None, timeout_s: float) -> TrackSamples:
        """Return what to store once the collection has ended, the request's height combined with the measured.

        Raises EnrolmentError when nothing is to be stored (forgotten meanwhile, no usable crop).
        """
        if self.cancelled:
            raise EnrolmentError(f"{self.person_id!r} was forgotten while track {self.track_id} was collected; "
                                 "nothing stored")
        if not self.descriptors:
            raise EnrolmentError(f"track {self.track_id}: no usable crop within {timeout_s:g} s; nothing stored")
        short = "" if self.done else f", {self.num_samples} asked: timeout after {timeout_s:g} s"
        if self.height is None:
            measured, note = None, "; no stereo height of the track received"
        else:
            h, sigma, n = self.height
            reason = height_error(h, sigma)
            measured = None if reason else (h, sigma)
            note = f"; measured height not stored: {reason}" if reason else \
                f"; measured height {h:.3f} ± {sigma:.3f} m ({n} stereo measurements)"
        height = given_height if measured is None else combine_heights(given_height, measured)
        return TrackSamples(np.stack(self.descriptors), list(self.thumbnails),
                            f"from track {self.track_id}{short}{note}", height)


class Enrolments:
    """The live-track collections of one reid node."""

    def __init__(self):
        """Start with no collection."""
        self.collecting: list[TrackCollection] = []

    def start(self, person_id: str, track_id: int, num_samples: int) -> TrackCollection:
        """Begin collecting ``track_id`` for ``person_id``; return the collection (end it with ``end``)."""
        collection = TrackCollection(person_id, track_id, num_samples)
        self.collecting.append(collection)
        return collection

    def end(self, collection: TrackCollection) -> None:
        """Stop following ``collection`` (its request has been answered)."""
        self.collecting.remove(collection)

    def tracks(self) -> set[int]:
        """Return the tracks whose crops are still wanted."""
        return {c.track_id for c in self.collecting if not c.finished}

    def add_frame(self, frame_key, samples, thumbnail=lambda pixels: None) -> list[TrackCollection]:
        """Offer one frame's ``samples`` [(track_id, descriptor, pixels)]; return the collections it completed.

        ``thumbnail(pixels)`` makes a sample's thumbnail, only for the samples taken.
        """
        completed = []
        for collection in self.collecting:
            for track_id, descriptor, pixels in samples:
                if track_id == collection.track_id and not collection.finished:
                    if collection.add(frame_key, descriptor, thumbnail(pixels)):
                        completed.append(collection)
        return completed

    def add_heights(self, heights) -> None:
        """Offer the tracks' filtered stereo heights [(track_id, height, sigma, measurements)]."""
        for collection in self.collecting:
            for track_id, height, sigma, measurements in heights:
                if track_id == collection.track_id:
                    collection.add_height(height, sigma, measurements)

    def forget(self, person_id: str) -> list[TrackCollection]:
        """Cancel the collections of ``person_id`` still running; return them.

        They would store the person again when they end.
        """
        running = [c for c in self.collecting if c.person_id == person_id and not c.finished]
        for collection in running:
            collection.cancel()
        return running
