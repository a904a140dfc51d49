# oca_bench — common commands. Everything runs inside the repo's own .venv.
PY      := .venv/bin/python
PIP     := .venv/bin/pip
STAMP   := .venv/.installed
TORCH   ?= torch==2.13.0
OUT     ?= $(CURDIR)/outputs
# the dashboard's port; the links runs print follow the same variable when exported
UI_PORT ?= $(or $(OCA_BENCH_UI_PORT),5000)
PYTEST_ARGS ?=
# pip's configured find-links (a folder of wheels on disk, e.g. the CPU torch), passed to uv
FIND_LINKS := $(shell python3 -m pip config get global.find-links 2>/dev/null)
UVPIP    = .venv/bin/uv pip install -q --python $(PY) $(if $(FIND_LINKS),--find-links $(FIND_LINKS))
# Python writes the bytecode of what a command imports, once (into .venv and the package), also
# where PYTHONDONTWRITEBYTECODE is set: else every process compiles torch, Lightning and MLflow
# again. On first import rather than at install: the suite imports a quarter of the modules.
unexport PYTHONDONTWRITEBYTECODE
# pytest-xdist workers (auto: one per core); WORKERS=0 runs the tests in one process
WORKERS ?= auto

.PHONY: install test test-full lint format run ui bench clean

install: $(STAMP)

$(STAMP): pyproject.toml oca_bench/data/_radius.cpp oca_bench/models/_point_ops.cpp \
  oca_bench/models/_gt_nodes.cpp
	@# open3d needs the system library libusb-1.0; install it when missing and we are root.
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0) || \
	      echo "warning: could not install libusb-1.0-0; open3d may fail to import"; \
	  else echo "warning: libusb-1.0 missing; install libusb-1.0-0 (needed by open3d)"; fi; \
	fi
	test -x $(PY) || python3 -m venv .venv
	@# torch first: $(TORCH) is the CPU build lying on disk here; GPU users: make install TORCH=torch.
	@# uv installs from its cache in parallel (about 30 s here against pip's 3 min), told where
	@# pip finds wheels on disk; pip does it all where uv cannot be installed. Our package's
	@# bytecode is written here (compileall), the dependencies' on first import (above).
	@if $(PIP) install -q --disable-pip-version-check uv >/dev/null 2>&1; then \
	  echo "installing with uv"; \
	  $(UVPIP) "$(TORCH)" && $(UVPIP) -e ".[dev,launchers]"; \
	  $(PY) -m compileall -q -j 0 oca_bench >/dev/null; \
	else \
	  echo "installing with pip (uv not available)"; \
	  $(PIP) install -q --upgrade pip && $(PIP) install -q "$(TORCH)" && \
	    $(PIP) install -q -e ".[dev,launchers]"; \
	fi
	touch $(STAMP)

test: install
	OMP_NUM_THREADS=1 $(PY) -m pytest -q -n $(WORKERS) $(PYTEST_ARGS)

test-full: install
	OMP_NUM_THREADS=1 $(PY) -m pytest -q -n $(WORKERS) -m "slow or not slow" $(PYTEST_ARGS)

lint: install
	.venv/bin/ruff check oca_bench tests
	.venv/bin/ruff format --check oca_bench tests

format: install
	.venv/bin/ruff check --fix oca_bench tests
	.venv/bin/ruff format oca_bench tests

run: install
	$(PY) -m oca_bench +experiment=zero_shot trainer.processes=2 trainer.num_threads=1 paths.outputs=$(OUT)

ui: install
	.venv/bin/mlflow server --backend-store-uri sqlite:///$(OUT)/mlflow.db \
	  --default-artifact-root $(OUT)/mlartifacts --host 127.0.0.1 --port $(UI_PORT)

bench: install
	$(PY) -m oca_bench.bench oca
	$(PY) -m oca_bench.bench data
	$(PY) -m oca_bench.bench model

clean:
	rm -rf outputs .pytest_cache .ruff_cache
