"""Rewrite the Python paths that the ROS wheels baked into their CMake exports.

The wheels were built under /opt/python/cp311-cp311; CMake refuses imported targets
whose include directories do not exist, so point them at this interpreter's dirs.
Idempotent: files already rewritten contain no build-machine prefix.
"""
import pathlib
import sys
import sysconfig

BUILD_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
BUILD_PURELIB = "/opt/python/cp311-cp311/lib/python3.11/site-packages"


def main() -> int:
    """Rewrite the build-machine Python paths in the ROS wheels' CMake exports; return 0."""
    share = pathlib.Path(sys.prefix) / "share"
    include = sysconfig.get_paths()["include"]
    purelib = sysconfig.get_paths()["purelib"]
    fixed = 0
    for path in share.glob("*/cmake/export_*__rosidl_generator_pyExport.cmake"):
        text = path.read_text()
        new = text.replace(BUILD_INCLUDE, include).replace(BUILD_PURELIB, purelib)
        if new != text:
            path.write_text(new)
            fixed += 1
    print(f"fix_cmake_paths: rewrote {fixed} CMake export file(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
