# tsm-harness: every target installs what it needs on a fresh Debian machine.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
LLVM_SO := /usr/lib/x86_64-linux-gnu/libLLVM.so.19.1
export DRJIT_LIBLLVM_PATH ?= $(LLVM_SO)
export PYTHONDONTWRITEBYTECODE := 1
# the benchmark meshes, when this checkout sits beside the project's shared folder (optional)
export TSMH_MESH_PATH ?= $(wildcard $(CURDIR)/../shared/meshes)

.PHONY: all deps system-deps browser-deps venv test test-slow report bench clean

all: test

# Debian packages: LLVM 19 for Mitsuba/Dr.Jit's LLVM backend, Mesa EGL + DRI for headless GL.
system-deps:
	@need=""; \
	[ -e $(LLVM_SO) ] || need="$$need libllvm19"; \
	ldconfig -p | grep -q 'libEGL.so.1 ' || need="$$need libegl1"; \
	ldconfig -p | grep -q 'libEGL_mesa' || need="$$need libegl-mesa0"; \
	[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || need="$$need libgl1-mesa-dri"; \
	ldconfig -p | grep -q 'libgbm.so.1 ' || need="$$need libgbm1"; \
	if [ -n "$$need" ]; then \
	  echo "installing Debian packages:$$need"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -q && $$SUDO apt-get install -y -q $$need; \
	fi

# Debian's headless Chromium, for the test that opens the report in a real browser (tests/pipeline/test_browser.py)
browser-deps:
	@command -v chromium >/dev/null || { \
	  echo "installing Debian packages: chromium"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -q && $$SUDO apt-get install -y -q --no-install-recommends chromium; }

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

venv: $(VENV)/.installed
deps: system-deps venv

test: deps browser-deps
	$(PY) -m pytest -q

test-slow: deps
	$(PY) -m pytest -q -m slow

report: deps
	$(VENV)/bin/tsmh report --suite default

bench: deps
	$(VENV)/bin/tsmh bench --json reports/bench.json

clean:
	rm -rf $(VENV) build *.egg-info
