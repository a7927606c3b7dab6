# The two commands a newcomer runs on a fresh machine: `make demo` and `make test`.
# Each builds .venv from nothing when it is missing (torch pinned to the CPU build on disk) and checks
# offscreen rendering first; run as root on Debian/Ubuntu, it installs the GL libraries if none works.
# MUJOCO_GL is not set here: socnav_mj picks EGL, then OSMesa (an explicit MUJOCO_GL is respected).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
GL_PACKAGES := libegl1 libgl1-mesa-dri libosmesa6

.PHONY: venv rendering demo test lint bench clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test]' torch==2.13.0
	touch $@

venv: $(BIN)/.installed

# One frame rendered with the backend socnav_mj selects; if that fails and we may install packages,
# install the Mesa GL libraries and check again (otherwise the error names the packages to install).
rendering: venv
	@$(BIN)/socnav-mj check-rendering 2>/dev/null || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing offscreen rendering libraries: $(GL_PACKAGES)"; \
	    DEBIAN_FRONTEND=noninteractive apt-get update -qq && \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(GL_PACKAGES) >/dev/null; \
	  fi; \
	  $(BIN)/socnav-mj check-rendering; }

demo: rendering
	$(BIN)/python -m socnav_mj.demo --out runs/demo

test: rendering
	$(BIN)/ruff check socnav_mj tests benchmarks assets
	$(BIN)/python -m pytest tests

lint: venv
	$(BIN)/ruff check socnav_mj tests benchmarks assets experiments

bench: venv
	$(BIN)/pip install --quiet -e '.[bench]' torch==2.13.0
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) build dist *.egg-info
