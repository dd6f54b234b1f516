# `make demo` and `make test` work on a fresh Debian machine: they install the Mesa packages
# needed for headless rendering when missing, create .venv, install the project, and set
# MUJOCO_GL themselves.
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= $(MUJOCO_GL)
APT_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libosmesa6

.PHONY: setup system-deps demo test benchmark clean

system-deps:
	@if ! dpkg -s $(APT_PACKAGES) >/dev/null 2>&1; then \
		echo "installing Mesa for headless rendering: $(APT_PACKAGES)"; \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $(APT_PACKAGES); \
	fi

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $@

setup: system-deps $(VENV)/.installed

demo: setup
	$(PY) -m zerograsp_env.evaluate --policy zerograsp --scenes 2 --seed 0 --record runs/demo.rrd --json runs/demo.json
	$(VENV)/bin/rerun rrd verify runs/demo.rrd

test: setup
	$(PY) -m pytest -q -n 2 --dist loadfile tests

benchmark: setup
	$(PY) -m zerograsp_env.evaluation.benchmark --json runs/benchmark.json

clean:
	rm -rf $(VENV) runs
