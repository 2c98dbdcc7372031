# The two README commands: `make demo` and `make test`. Both create .venv when missing and install the
# project into it (editable, with the dev extra), so they work on a fresh machine with only Python 3.11.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test bench bench-peers bench-gpu install clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/crowd run examples/tilt_crowd.toml --output out/demo --overwrite
	$(VENV)/bin/crowd export out/demo/shot.h5 -o out/demo/shot.usdc --overwrite
	$(VENV)/bin/crowd preview out/demo/shot.h5 -o out/demo/preview.mp4 --plot out/demo/diagnostics.png --overwrite
	@echo "make demo: the shot is in out/demo: shot.h5 (cache), shot.usdc (USD for Blender, Houdini, usdview),"
	@echo "  preview.mp4 (movie), diagnostics.png (deviation, energy, contacts, substeps per frame),"
	@echo "  summary.json and scene.resolved.json"

test: $(STAMP)
	$(PY) tests/data/fetch.py  # real meshes from Debian's registry into .data/ (never fails)
	$(PY) -m pytest tests -q -n auto --dist loadfile --no-loadscope-reorder  # one worker per core, each test
	# file on one worker, in collection order (tests/conftest.py puts the minutes-long files first; xdist's
	# default order, most tests first, left the one-test ten-second shot of 222 s to the end of the run)

bench: $(STAMP)
	$(PY) bench/floor.py
	$(PY) bench/svd.py
	$(PY) bench/fem_step.py
	$(PY) bench/peers.py --only ours,numpy
	$(PY) bench/volume_step.py
	$(PY) bench/contact_step.py
	$(PY) bench/crowd_frame.py
	$(PY) bench/preview_render.py
	@test -f out/demo/shot.h5 || $(MAKE) demo
	$(PY) bench/output_overhead.py
	$(PY) bench/launch.py

# Where a CUDA device is present: the same results on CUDA as on the CPU, the gpu tests, the benchmarks on CUDA.
bench-gpu: $(STAMP)
	$(PY) bench/gpu.py

# The explicit substep against Newton and Genesis, installed from PyPI into their own venv (the bench extra).
bench-peers:
	@test -x .venv-bench/bin/python || $(PYTHON) -m venv .venv-bench
	.venv-bench/bin/python -m pip install --quiet -e ".[bench]"
	.venv-bench/bin/python bench/peers.py --sizes 10k,100k,1M

clean:
	rm -rf $(VENV) .venv-bench out .pytest_cache examples/.crowd-cache
