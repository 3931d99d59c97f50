#!/usr/bin/env bash
# System packages (Debian 12): what the colcon build needs (cmake, a C++ compiler, Python
# headers) and Aravis for GenICam cameras.
set -euo pipefail
missing=()
command -v cmake >/dev/null || missing+=(cmake)
command -v g++ >/dev/null || missing+=(g++)
command -v make >/dev/null || missing+=(make)
inc=$(python3 -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
[ -f "$inc/Python.h" ] || missing+=(python3-dev)
python3 -c 'import venv, ensurepip' 2>/dev/null || missing+=(python3-venv)
# GenICam cameras (camera_node aravis: sources) and the simulated GigE Vision camera the tests use.
ls /usr/lib/*/girepository-1.0/Aravis-0.8.typelib >/dev/null 2>&1 || missing+=(gir1.2-aravis-0.8 libaravis-0.8-0)
[ -d /usr/lib/python3/dist-packages/gi ] || missing+=(python3-gi)
command -v arv-fake-gv-camera-0.8 >/dev/null || missing+=(aravis-tools)
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "installing system packages: ${missing[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
else
  echo "error: missing system packages: ${missing[*]} (install them with apt-get as root)" >&2
  exit 1
fi
