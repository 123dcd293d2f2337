# dynadepth_ros: the two commands of the README are `make demo` and `make test`.
# Both do all set-up themselves (a .venv with pinned dependencies from requirements.txt).
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp
# Wheel-installed ROS packages register themselves under the venv prefix.
export AMENT_PREFIX_PATH := $(abspath $(VENV))$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH),)
export RMW_IMPLEMENTATION ?= rmw_fastrtps_cpp
PYTEST_ARGS ?=

.PHONY: setup demo test lint typecheck pytest bench model clean

setup: $(STAMP)

# Re-runs only when the pinned requirements or the package metadata change.
$(STAMP): requirements.txt setup.py setup.cfg
	@start=$$(date +%s); \
	set -e; \
	test -x $(PY) || python3 -m venv $(VENV); \
	$(PY) -m pip install --quiet --upgrade "pip==25.3" 2>/dev/null || true; \
	$(PY) -m pip install --quiet -r requirements.txt; \
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .; \
	$(PY) -c "import torch; assert torch.__version__.startswith('2.13.0'), torch.__version__"; \
	touch $(STAMP); \
	echo "make setup: .venv ready in $$(( $$(date +%s) - start )) s"

demo: setup
	$(PY) -m dynadepth_ros.demo

lint: setup
	$(VENV)/bin/ruff check dynadepth_core dynadepth_ros tests benchmarks

typecheck: setup
	$(VENV)/bin/mypy dynadepth_core dynadepth_ros

pytest: setup
	$(VENV)/bin/pytest $(PYTEST_ARGS)

test: setup
	@start=$$(date +%s); \
	set -e; \
	$(VENV)/bin/ruff check dynadepth_core dynadepth_ros tests benchmarks; \
	$(VENV)/bin/mypy dynadepth_core dynadepth_ros; \
	$(VENV)/bin/pytest $(PYTEST_ARGS); \
	echo "make test: lint, type check and tests passed in $$(( $$(date +%s) - start )) s"

bench: setup
	$(PY) -m benchmarks.run_all

# Reproduce the shipped models (renders its data, trains DynaDepth + the vision-only baseline, calibrates,
# ships into dynadepth_core/models); resumable: run it again after an interruption. ~1-2 h on 2 cores.
model: setup
	$(PY) -m dynadepth_core.training.recipe --recipe config/ship.yaml --out runs/ship

clean:
	rm -rf $(VENV) build install log out .pytest_cache .mypy_cache .ruff_cache
