# One entry point for everything CI runs: lint, format check, type check, tests.
# Installs come from the lock files in requirements/ (pip --require-hashes); `make lock`
# is the only way they change. docs/contributing.md says why and how.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
LOCK := requirements/dev.lock
TRAIN_LOCK := requirements/train.lock
# `make test-latest`: the newest Python pyproject.toml allows on this machine (3.13 here) with the newest releases
# pyproject.toml allows, in a venv of its own
LATEST_VENV ?= .venv-latest
LATEST_PYTHON ?= $(shell for v in 3.13 3.12; do \
	for p in $$(command -v python$$v) $$(pyenv root 2>/dev/null)/versions/$$v*/bin/python$$v; do \
	[ -x "$$p" ] && "$$p" -c '' 2>/dev/null && echo "$$p" && exit 0; done; done; echo python3)
# uv comes with the dev install; UV=... names another (the first lock was written so)
UV ?= $(VENV)/bin/uv
UV_COMPILE = $(UV) pip compile --quiet --generate-hashes --no-emit-find-links \
	--custom-compile-command 'make lock'

.PHONY: test test-latest lint typecheck pytest demo bench docs schema lock train-env

$(VENV)/.installed: $(LOCK) pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --require-hashes -r $(LOCK)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

test: $(VENV)/.installed lint typecheck pytest

lint: $(VENV)/.installed
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports

# MYPY_FLAGS: test-latest checks against its own Python (numpy 2.5's stubs are for 3.12+)
typecheck: $(VENV)/.installed
	$(VENV)/bin/mypy $(MYPY_FLAGS)

# every core (pytest-xdist), a test file per worker at a time: its module fixtures are set up once
PYTEST_FLAGS ?= -n auto --dist loadfile
pytest: $(VENV)/.installed
	$(VENV)/bin/pytest $(PYTEST_FLAGS)

# Drift found on purpose: no lock, the newest allowed releases, the newest Python, every check.
test-latest:
	rm -rf $(LATEST_VENV)
	$(LATEST_PYTHON) -m venv $(LATEST_VENV)
	$(LATEST_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST_VENV)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e '.[dev]'
	touch $(LATEST_VENV)/.installed
	$(MAKE) VENV=$(LATEST_VENV) lint typecheck pytest MYPY_FLAGS="--python-version $$(\
		$(LATEST_VENV)/bin/python -c 'import sys; print("%d.%d" % sys.version_info[:2])')"

# Re-resolve the locks (newest allowed releases today), with hashes, for every Python the
# project supports; commit the result with the reason.
lock:
	$(UV_COMPILE) --universal pyproject.toml requirements/build.in --extra dev -o $(LOCK)
	$(UV_COMPILE) --python-version 3.11 --find-links /opt/wheels -c $(LOCK) \
		pyproject.toml requirements/build.in --extra dev --extra train -o $(TRAIN_LOCK)

# The training extra (CPU PyTorch) on top of the dev install: perception/models/MODEL_CARD.md
train-env: $(VENV)/.installed
	$(PY) -m pip install --quiet --require-hashes -r $(TRAIN_LOCK)

demo: $(VENV)/.installed ## set up and run the main job: the house built in the simulated cell
	$(VENV)/bin/eif-exec run plans/house.yaml --sim --calibration-error 1.5 --data eif-data

# Every benchmark, one at a time, each writing docs/results/NAME.json, then the docs'
# tables rendered from them (about an hour on 2 cores: README, Development). The soak and
# the fault run are shortened here (20 and 5 jobs); their exit 1 on a failed check is
# reported, not fatal, as the fleet's.
bench: $(VENV)/.installed
	$(PY) benchmarks/bench_compile.py --repeat 5
	$(PY) benchmarks/bench_import.py
	$(PY) benchmarks/bench_stability.py
	$(PY) benchmarks/bench_knobs.py
	$(PY) benchmarks/bench_classical.py
	$(PY) benchmarks/bench_onnx.py
	$(PY) benchmarks/bench_sweep.py
	$(PY) benchmarks/bench_robust.py
	$(PY) benchmarks/bench_far.py
	$(PY) benchmarks/render_compare.py
	$(PY) benchmarks/bench_arm.py
	$(PY) benchmarks/bench_tool.py
	$(PY) benchmarks/bench_rtde_load.py
	$(PY) benchmarks/bench_store.py
	$(PY) benchmarks/bench_recorder.py
	$(PY) benchmarks/bench_record_job.py
	$(PY) benchmarks/bench_spanning.py
	$(PY) benchmarks/bench_defects.py --jobs 12
	$(PY) benchmarks/bench_learning.py
	$(PY) benchmarks/bench_builds.py
	$(PY) benchmarks/bench_api.py
	-$(PY) benchmarks/bench_fleet.py
	-$(PY) benchmarks/bench_soak.py --jobs 20
	-$(PY) benchmarks/bench_faults.py --jobs 5 --seed 1
	$(MAKE) docs

# The figure tables in docs/*.md rendered from docs/results/*.json (the benchmarks write
# them); tests/benchmarks/test_render_docs.py fails when a table is stale
docs: $(VENV)/.installed
	$(PY) benchmarks/render_docs.py

schema: $(VENV)/.installed
	$(VENV)/bin/eif-exec schema > plans/plan.schema.json
