# Two commands do all the set-up: `make repro` (main job) and `make test` (tests).
# Both create .venv when it is missing and install the pinned requirements.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PORT ?= 5000
HOST ?= 127.0.0.1

.PHONY: repro repro-seeds rehearse test test-fast lint format ui venv viewer plots clean-venv push pull

# The bytecode of the installed packages is written once, here, by compileall on every
# core: pip's own --compile is serial, and leaving it to first use fails where
# PYTHONDONTWRITEBYTECODE is set (as in many container images): there every stage process
# would compile torch, mlflow and dvc from source again (docs/performance.md).
# torch's test helpers are skipped: one of them is Python 3.12 syntax.
$(STAMP): requirements.lock pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --disable-pip-version-check -q --no-compile -c requirements.lock -r requirements.lock
	$(BIN)/pip install --disable-pip-version-check -q --no-compile --no-deps --no-build-isolation -e .
	$(BIN)/python -m compileall -qq -j 0 -x '/torch/testing/_internal/' \
		$$($(BIN)/python -c "import sysconfig; print(sysconfig.get_path('purelib'))") \
		|| echo "warning: some installed modules did not compile; Python compiles them on import"
	touch $(STAMP)

venv: $(STAMP) viewer

# The browser scripts of the two offline pages, from npm, each pinned by a lock and
# copied with its licences into reports/vendor/ (git-ignored, built per machine): the
# 3D viewer of reports/index.html (@google/model-viewer, tools/viewer/package-lock.json)
# and Vega for the `dvc plots show` / `dvc plots diff` page (tools/plots/, whose
# template.html .dvc/config names as plots.html_template). Without npm it warns: the
# report page shows its tables, curves and figures without the viewer, and the plots
# page loads Vega from a CDN (offline it says to run this).
viewer: $(STAMP)
	$(BIN)/python -m tools.vendor_viewer

# The training curves of every setting in DVC's page, offline: dvc_plots/index.html.
plots: $(STAMP) viewer
	$(BIN)/dvc plots show

# PROFILE=tiny|cpu|paper switches params.yaml's `profile:` before reproducing.
# JOBS=N runs up to N stages at a time (tools/repro_parallel.py: each one a
# `dvc repro --single-item`, the cores split between them, a GPU each where there are
# GPUs); JOBS=1 is a plain serial `dvc repro`. auto: one a GPU, else one a core (<= 8).
JOBS ?= auto
repro: $(STAMP) viewer
	@if [ -n "$(PROFILE)" ]; then $(BIN)/python -m pipeline profile $(PROFILE); fi
	PATH="$(CURDIR)/$(BIN):$$PATH" $(if $(filter 1,$(JOBS)),$(BIN)/dvc repro,$(BIN)/python -m tools.repro_parallel --jobs $(JOBS))

# The seed replicas (params.yaml `seeds:`): the settings the paper's claims compare, twice
# more, and the claims decided over the seeds (seeds/README.md). Its own pipeline
# (seeds/dvc.yaml), after whatever of the default one it needs.
repro-seeds: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(if $(filter 1,$(JOBS)),$(BIN)/dvc repro seeds/dvc.yaml,$(BIN)/python -m tools.repro_parallel --jobs $(JOBS) seeds/dvc.yaml)

# The researcher's path on real-format fixture data: every setting through the whole graph
# on the paper profile (256 px) with a short schedule, in a temporary copy (tools/rehearse.py).
rehearse: $(STAMP)
	OMP_NUM_THREADS=$${OMP_NUM_THREADS:-2} $(BIN)/python -m tools.rehearse --settings all

# The bulk outputs (data/, models/, reports/eval/) travel through the default DVC remote
# (`dvc remote add -d NAME URL`, README "Sharing results"); the small ones are in git.
push: $(STAMP)
	$(BIN)/dvc push

pull: $(STAMP)
	$(BIN)/dvc pull

# Torch runs on 1 thread per test process; TEST_WORKERS processes (pytest-xdist) use the
# cores. --dist loadfile keeps a file's tests in one worker (and the three modules that
# share the tiny whole-graph run together: tests/conftest.py), so a module- or
# session-scoped fixture is built once; --no-loadscope-reorder keeps the order of
# tests/conftest.py (the longest first). TEST_WORKERS=0 runs in this process.
# --durations lists the 25 slowest tests (setup included) at the end: where CI time goes.
TEST_WORKERS ?= 2
test: lint viewer
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder --durations=25 $(PYTEST_ARGS)

# The unit tests alone, in under 3 minutes on 2 workers: `make test` without ruff, the
# modules that run the whole DVC graph (marker `graph`, set in tests/conftest.py) and the
# other end-to-end checks (marker `slow`).
test-fast: $(STAMP)
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile -m "not graph and not slow" $(PYTEST_ARGS)

# The benchmarks as one table, docs/benchmarks.md (benchmarks/run_all.py), on
# BENCH_THREADS torch threads each; BENCH_ARGS=--quick takes the smallest sizes. Not
# part of `make test`: it measures this machine.
BENCH_THREADS ?= 1
.PHONY: bench
bench: $(STAMP)
	$(BIN)/python -m benchmarks.run_all --threads $(BENCH_THREADS) $(BENCH_ARGS)

# One formatter and linter for the whole tree (ruff; settings in pyproject.toml).
lint: $(STAMP)
	$(BIN)/ruff format --check .
	$(BIN)/ruff check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# The MLflow UI on the embedded SQLite store, bound to 127.0.0.1 unless HOST is given.
ui: $(STAMP)
	@echo "MLflow UI: http://$(HOST):$(PORT)"
	@echo "  (MLflow 3.18: click 'Model training' at the top left once, so experiments open on their runs)"
	MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false $(BIN)/mlflow ui --host $(HOST) --port $(PORT) \
		--backend-store-uri sqlite:///$(CURDIR)/mlflow.db \
		--default-artifact-root file://$(CURDIR)/mlartifacts --workers 1

clean-venv:
	rm -rf $(VENV)
