"""Argument parser whose usage errors are one ``error: ...`` line on stderr (exit 2)."""
from __future__ import annotations

import argparse
import math
import sys


class ArgumentParser(argparse.ArgumentParser):
    """argparse.ArgumentParser without the usage dump on bad arguments."""

    def error(self, message):
        """Print ``message`` with a pointer to ``--help`` and exit with status 2."""
        print(f"error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """Split off ``--ros-args ...`` from the command's own arguments; ROS arguments go to rclpy untouched."""
    if "--ros-args" not in argv:
        return list(argv), []
    split = argv.index("--ros-args")
    return argv[:split], argv[split:]


def positive_float(text: str) -> float:
    """Parse a finite number > 0 (an argparse type: argparse reports the bad value)."""
    value = float(text)
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(text)
    return value


def positive_int(text: str) -> int:
    """Parse an integer >= 1 (an argparse type)."""
    value = int(text)
    if value < 1:
        raise ValueError(text)
    return value
