"""A one-line stderr progress bar for long CLI loops (shown on a terminal or on request)."""
from __future__ import annotations

import sys

_WIDTH = 30


class ProgressBar:
    """Callable ``(done, total, label)`` redrawing ``label [#####-----] done/total`` in place."""

    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stderr

    def __call__(self, done: int, total: int, label: str) -> None:
        """Redraw the bar for ``done`` of ``total``; the last step ends the line."""
        filled = _WIDTH * done // max(total, 1)
        end = "\n" if done >= total else ""
        self.stream.write(f"\r{label} [{'#' * filled}{'-' * (_WIDTH - filled)}] {done}/{total}{end}")
        self.stream.flush()


def progress_bar(requested: bool) -> ProgressBar | None:
    """Return a bar when ``requested`` or stderr is a terminal, else None (quiet logs and pipes)."""
    return ProgressBar() if requested or sys.stderr.isatty() else None
