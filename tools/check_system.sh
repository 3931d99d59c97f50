#!/usr/bin/env bash
# System packages (Debian 12): what the colcon build needs (cmake, a C++ compiler, Python
# headers), and Aravis for GenICam cameras. Run as root, missing ones are installed; otherwise
# missing build tools are an error and a missing Aravis a warning (camera_node's aravis:
# sources and their tests need it, nothing else does).
set -euo pipefail
missing=()
command -v cmake >/dev/null || missing+=(cmake)
command -v g++ >/dev/null || missing+=(g++)
command -v make >/dev/null || missing+=(make)
inc=$(python3 -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
[ -f "$inc/Python.h" ] || missing+=(python3-dev)
python3 -c 'import venv, ensurepip' 2>/dev/null || missing+=(python3-venv)
optional=()
ls /usr/lib/*/girepository-1.0/Aravis-0.8.typelib >/dev/null 2>&1 || optional+=(gir1.2-aravis-0.8 libaravis-0.8-0)
[ -d /usr/lib/python3/dist-packages/gi ] || optional+=(python3-gi)
# arv-fake-gv-camera-0.8, the simulated GigE Vision camera the tests and the benchmark use.
command -v arv-fake-gv-camera-0.8 >/dev/null || optional+=(aravis-tools)
all=("${missing[@]}" "${optional[@]}")
[ ${#all[@]} -eq 0 ] && exit 0
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "installing system packages: ${all[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${all[@]}"
elif [ ${#missing[@]} -gt 0 ]; then
  echo "error: missing system packages: ${missing[*]} (install them with apt-get as root)" >&2
  exit 1
else
  echo "warning: missing system packages: ${optional[*]} (GenICam cameras; install them with apt-get as root)" >&2
fi
