# The two commands of the README: `make demo` and `make test`.
# Each creates or reuses the local virtual environment .venv and builds the
# Cython kernels in place.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
RUNTIME := $(VENV)/.runtime-installed
DEV := $(VENV)/.dev-installed
KERNELS := $(wildcard cython_ext/*.pyx)

.PHONY: demo test build bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip setuptools wheel "Cython>=3.0" "numpy>=1.26"

# Runtime only: what the drone installs (no torch).
$(RUNTIME): pyproject.toml setup.py | $(PY)
	$(PY) -m pip install -q --no-build-isolation -e .
	touch $@

# Development: the offline torch half and the test tools as well.
$(DEV): pyproject.toml setup.py $(RUNTIME)
	$(PY) -m pip install -q --no-build-isolation -e ".[train,test,hw]"
	touch $@

build: $(RUNTIME) $(KERNELS)
	$(PY) setup.py -q build_ext --inplace

demo: build
	$(PY) -m hrstereo.cli demo --out out/demo

test: build $(DEV)
	$(PY) -m pytest -q -ra

bench: build
	$(PY) bench/sgbmp.py
	$(PY) bench/pipeline.py

clean:
	rm -rf build cython_ext/*.c runtime/hrstereo/*.so
