# One entry point for everything CI runs: lint, format check, type check, tests.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: test lint typecheck pytest demo bench schema

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

test: $(VENV)/.installed lint typecheck pytest

lint: $(VENV)/.installed
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports

typecheck: $(VENV)/.installed
	$(VENV)/bin/mypy

pytest: $(VENV)/.installed
	$(VENV)/bin/pytest

demo: $(VENV)/.installed ## set up and run the main job: the house built in the simulated cell
	$(VENV)/bin/eif-exec run plans/house.yaml --sim --calibration-error 1.5 --data eif-data

bench: $(VENV)/.installed
	$(PY) benchmarks/bench_compile.py --repeat 5
	$(PY) benchmarks/bench_import.py
	$(PY) benchmarks/bench_knobs.py
	$(PY) benchmarks/bench_classical.py
	$(PY) benchmarks/bench_onnx.py
	$(PY) benchmarks/bench_sweep.py
	$(PY) benchmarks/bench_far.py
	$(PY) benchmarks/bench_arm.py
	$(PY) benchmarks/bench_tool.py
	$(PY) benchmarks/bench_store.py
	$(PY) benchmarks/bench_recorder.py
	$(PY) benchmarks/bench_rtde_load.py
	-$(PY) benchmarks/bench_soak.py --jobs 100
	-$(PY) benchmarks/bench_faults.py --jobs 20 --seed 1

schema: $(VENV)/.installed
	$(VENV)/bin/eif-exec schema > plans/plan.schema.json
