# GI Map Tree: `make demo` and `make test` set everything up on a fresh machine.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
DEMO := build/demo
DEMO_BAKE := --depth 3 --levels 1 --res 32 --samples 32
PORT ?= 8000
WORKERS ?= 1

.PHONY: setup demo test bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

demo: setup
	$(PY) -m farm scene demo $(DEMO)/demo.blend
	@start=$$(date +%s); \
	$(PY) -m farm bake $(DEMO)/demo.blend --out $(DEMO)/store $(DEMO_BAKE); \
	rc=$$?; echo "demo bake took $$(( $$(date +%s) - start ))s; store: $(abspath $(DEMO))/store"; \
	test $$rc -eq 0
	$(PY) -m farm serve --store $(DEMO)/store --port $(PORT) --workers $(WORKERS)

test: setup
	$(PY) -m pytest

bench: setup
	$(PY) tests/bench/run_all.py

clean:
	rm -rf build dist
