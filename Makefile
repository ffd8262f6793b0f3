# Every target does all the set-up on a fresh machine: a .venv, torch first (CPU build by default;
# an unpinned torch pulls a multi-GB CUDA build), then the package with its extras: `integrations`
# (opencv, scikit-image, tqdm, matplotlib) and `dev` (kornia, pytest, pytest-xdist, ruff). `pip install augundo`
# alone gives the library with torch and numpy only.
PYTHON ?= python3
TORCH ?= torch==2.13.0
TORCH_INDEX ?=
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.augundo-installed
THREADS ?= 2
# make test: pytest-xdist workers, one thread each (most tests are single-threaded work and
# subprocess start-ups; two 1-thread workers keep both cores busy: 5.9 against 8.6 minutes serially)
TEST_JOBS ?= 2
TEST_THREADS ?= 1

.PHONY: setup lint test test-all demo bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q "$(TORCH)" $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX))
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .

test: lint
	OMP_NUM_THREADS=$(TEST_THREADS) $(BIN)/python -m pytest -q -n $(TEST_JOBS)

test-all: $(STAMP)
	OMP_NUM_THREADS=$(TEST_THREADS) $(BIN)/python -m pytest -q -n $(TEST_JOBS) -m ''

demo: $(STAMP)
	OMP_NUM_THREADS=$(THREADS) $(BIN)/python examples/roundtrip.py
	OMP_NUM_THREADS=$(THREADS) $(BIN)/python examples/demo.py

bench: $(STAMP)
	OMP_NUM_THREADS=$(THREADS) $(BIN)/python benchmarks/augment.py --threads $(THREADS)
	OMP_NUM_THREADS=$(THREADS) $(BIN)/python benchmarks/train_step.py --threads $(THREADS)

clean:
	rm -rf $(VENV) runs data examples/out
