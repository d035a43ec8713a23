# GI Map Tree: `make demo` and `make test` set everything up on a fresh machine.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
DEMO := build/demo
DEMO_BAKE := --depth 3 --levels 1 --res 32 --samples 32 --bases
PORT ?= 8000
WORKERS ?= 1

BLENDER_EXT = $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py
EXR_WHEEL_PLATFORMS := manylinux_2_28_x86_64 manylinux_2_28_aarch64 win_amd64 macosx_11_0_arm64 macosx_10_15_x86_64
VERSION := $(shell sed -n 's/^version = "\(.*\)"/\1/p' blender_manifest.toml)

VIEWER_SOURCES := $(shell find viewer/src -type f) viewer/index.html viewer/warp_test.html viewer/probe_grid.html \
	viewer/vite.config.js viewer/package-lock.json

# Every Blender the extension claims besides the main venv's 5.0: each LTS release's bpy module
# in its own venv, for the tests marked every_blender (tests/blender/test_blender_versions.py).
OTHER_BLENDERS := 4.2.23 4.5.18
BLENDER_TEST_PACKAGES := numpy==1.26.4 OpenEXR==3.5.3 zstandard==0.26.0 pytest==9.2.0 \
	httpx==0.29.0 trimesh==5.2.0 rtree==1.4.1 opencv-contrib-python-headless==4.10.0.84
BLENDER_VENVS := $(foreach v,$(OTHER_BLENDERS),.venvs/blender-$(basename $(v))/.installed)

.PHONY: setup viewer chromium nginx blenders demo test bench extension clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

blenders: $(BLENDER_VENVS)

.venvs/blender-%/.installed: Makefile
	test -x .venvs/blender-$*/bin/python || $(PYTHON) -m venv .venvs/blender-$*
	.venvs/blender-$*/bin/python -m pip install -q --upgrade pip
	.venvs/blender-$*/bin/python -m pip install -q bpy==$(filter $*.%,$(OTHER_BLENDERS)) \
	  $(BLENDER_TEST_PACKAGES)
	touch $@

# Two builds (viewer/vite.config.js): dist/, what visitors get; dist-test/, the same viewer with
# the hooks and pages the tests and benchmarks drive (farm serve --viewer viewer/dist-test).
viewer: viewer/dist/index.html viewer/dist-test/index.html

viewer/node_modules/.package-lock.json: viewer/package-lock.json
	cd viewer && npm ci --no-audit --no-fund --loglevel=error

viewer/dist/index.html: $(VIEWER_SOURCES) viewer/node_modules/.package-lock.json
	cd viewer && npx vite build --logLevel warn

viewer/dist-test/index.html: $(VIEWER_SOURCES) viewer/node_modules/.package-lock.json
	cd viewer && npx vite build --mode test --logLevel warn

# The browser tests drive Debian's Chromium (never a downloaded browser).
chromium:
	@command -v chromium >/dev/null || (apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium)

# A published folder is tested on Debian's nginx, a static host with no farm process.
nginx:
	@command -v nginx >/dev/null || (apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq nginx-light)

demo: setup viewer
	$(PY) -m farm scene demo $(DEMO)/demo.blend
	@start=$$(date +%s); \
	$(PY) -m farm bake $(DEMO)/demo.blend --out $(DEMO)/store $(DEMO_BAKE); \
	rc=$$?; echo "demo bake took $$(( $$(date +%s) - start ))s; store: $(abspath $(DEMO))/store"; \
	test $$rc -eq 0
	$(PY) -m farm serve --store $(DEMO)/store --port $(PORT) --workers $(WORKERS) --split-tolerance 0.05

test: setup viewer chromium nginx blenders
	cd viewer && node --test test/
	$(PY) -m pytest

# The load benchmark compares the farm with nginx, driven by wrk (both Debian's).
bench: setup viewer chromium
	@command -v wrk >/dev/null && command -v nginx >/dev/null || (apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq wrk nginx-light)
	$(PY) tests/bench/run_all.py

# The extension carries the visitors' viewer build (addon/web_viewer), which its Publish for
# Web copies into the folder it writes.
extension: setup viewer/dist/index.html
	rm -rf addon/web_viewer && cp -r viewer/dist addon/web_viewer
	@for plat in $(EXR_WHEEL_PLATFORMS); do \
	  ls wheels/openexr-3.5.3-cp311-cp311-$$plat.whl >/dev/null 2>&1 || \
	  $(PY) -m pip download -q --only-binary=:all: --no-deps --python-version 3.11 \
	    --platform $$plat OpenEXR==3.5.3 -d wheels || exit 1; \
	done
	mkdir -p dist
	$(PY) $(BLENDER_EXT) build --source-dir . --output-dir dist
	$(PY) $(BLENDER_EXT) validate dist/gimap_tree-$(VERSION).zip

clean:
	rm -rf build dist addon/web_viewer
