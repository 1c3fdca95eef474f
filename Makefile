# The front door. `make demo` and `make test` are the README's two commands; both set up the
# environment themselves on a machine with nothing but Python 3.11.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

# Nothing phones home: Prefect, MLflow and DVC telemetry off.
export DO_NOT_TRACK := true
export MLFLOW_DISABLE_TELEMETRY := true
export PREFECT_SERVER_ANALYTICS_ENABLED := false
export DVC_NO_ANALYTICS := 1

.PHONY: setup demo plots mlflow-ui test test-fast lint format bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	@# the NN's and the RNN's numba kernels, compiled once per machine into their __pycache__
	@# (10–15 s; a first training stage would otherwise compile them on one core while the other idles)
	$(BIN)/python -c "from tirelake.models import nn_kernels, rnn_kernels; nn_kernels.warm_up(); rnn_kernels.warm_up()"
	touch $(STAMP)

## The main job, end to end on the embedded defaults: dvc repro (what it will do and how long
## first, each stage's time at the end: benchmarks/bench_demo.py), then the NRMS table.
demo: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/python -m benchmarks.bench_demo
	@cat reports/nrms_table.md
	@echo "Figures: reports/figures/*.png; interactive: make plots; runs and models: make mlflow-ui"

## The DVC plots as one offline HTML page (vega inlined): reports/plots-html/index.html
plots: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/dvc plots show -o reports/plots-html

## Browse the MLflow store the pipeline writes (http://127.0.0.1:5000)
mlflow-ui: $(STAMP)
	@test -f mlflow.db && MLFLOW_TRACKING_URI="sqlite:///$(CURDIR)/mlflow.db" $(BIN)/python -c \
	  "from tirelake import tracking; print('Open:', *tracking.ui_links('http://127.0.0.1:5000'), sep='\n  ')" || true
	MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false $(BIN)/mlflow ui --backend-store-uri "sqlite:///$(CURDIR)/mlflow.db" \
	  --default-artifact-root "$(CURDIR)/mlruns" --host 127.0.0.1 --port 5000

## The local services on 127.0.0.1: Prefect server (http://127.0.0.1:4200), served deployments, MLflow UI (:5000)
.PHONY: serve stop
serve: $(STAMP)
	$(BIN)/tirelake serve

## Stop exactly the processes `make serve` started, by the pids in .prefect/run/
stop: $(STAMP)
	$(BIN)/tirelake stop

## The whole test suite, slow end-to-end tests included (what CI runs).
test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/python -m pytest

## Quick loop while developing: skips the slow end-to-end tests.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" -x -q

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

format: $(STAMP)
	$(BIN)/ruff format src tests benchmarks
	$(BIN)/ruff check --fix src tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
