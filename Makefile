# Two commands a user needs: `make demo` and `make test`. Both set up on demand.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
DEPS_STAMP := $(VENV)/.deps-installed
BUILD_STAMP := install/.build-stamp
PKG_SOURCES := package.xml setup.py setup.cfg resource/bifocal_reid_ros $(shell find msg_defs compat -type f) \
  $(wildcard config/*.yaml config/*.xml config/scenarios/*.yaml launch/*.py)

.PHONY: setup system demo test bench soak faults netns lock clean

# The system check takes milliseconds, so it runs every time: packages added later
# (Aravis) reach existing checkouts too.
setup: system $(BUILD_STAMP)

system:
	bash tools/check_system.sh

$(PY): | system
	$(PYTHON) -m venv $(VENV)

$(DEPS_STAMP): requirements.lock | $(PY)
	$(PY) -m pip install --quiet --no-deps -r requirements.lock
	$(PY) tools/fix_cmake_paths.py
	touch $@

$(BUILD_STAMP): $(DEPS_STAMP) $(PKG_SOURCES)
	bash tools/build.sh
	touch $@

demo: setup
	bash tools/with_env.sh python -m bifocal_reid_ros.demo

test: setup
	bash tools/with_env.sh python -m pytest --durations=15 test

bench: setup
	bash tools/with_env.sh python -m bifocal_reid_ros.bench

# Reliability runs too long for CI; results in docs/results/reliability/.
soak: setup
	bash tools/with_env.sh python -m bifocal_reid_ros.reliability.soak --minutes 30

faults: setup
	bash tools/with_env.sh python -m bifocal_reid_ros.reliability.faults

netns: setup
	bash tools/with_env.sh python -m bifocal_reid_ros.reliability.netns

# Re-resolve requirements.txt in a scratch venv and write the full lock.
lock:
	rm -rf .lock-venv && $(PYTHON) -m venv .lock-venv
	.lock-venv/bin/pip install --quiet -r requirements.txt
	.lock-venv/bin/python tools/lock.py requirements.lock
	rm -rf .lock-venv

clean:
	rm -rf build install log $(VENV)
