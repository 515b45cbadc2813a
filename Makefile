# Two commands on a fresh machine (each creates .venv on first use):
#   make train   the main job: learn the pendulum swing-up online, TensorBoard logs in runs/
#   make test    the default test suite (what CI runs)
# make docs builds the documentation site with the API reference (strict) into site/.
# TORCH_SPEC picks the PyTorch build: the default is the CPU wheel this project is tested with.
# With a GPU, e.g.: make test TORCH_SPEC="torch==2.13.0 --index-url https://download.pytorch.org/whl/cu126"

PYTHON ?= python3
TORCH_SPEC ?= torch==2.13.0
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install train test test-slow bench lint docs clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(TORCH_SPEC)
	$(BIN)/python -m pip install --quiet -e ".[dev,plot,docs]"
	touch $(STAMP)

install: $(STAMP)

train: $(STAMP)
	$(BIN)/python scripts/train_pendulum.py $(ARGS)

test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist worksteal

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist worksteal -m slow

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py
	$(BIN)/python benchmarks/bench_moments.py
	$(BIN)/python benchmarks/bench_online.py
	$(BIN)/python benchmarks/learning_curve.py

docs: $(STAMP)
	$(BIN)/mkdocs build --strict

lint: $(STAMP)
	$(BIN)/ruff check torchgpvi scripts benchmarks tests
	$(BIN)/ruff format --check torchgpvi scripts benchmarks tests

clean:
	rm -rf $(VENV) runs .pytest_cache site
