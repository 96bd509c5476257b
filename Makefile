# motionkit: `make demo` and `make test` set themselves up in .venv.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found (motionkit needs Python 3.11)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: setup
	OMP_NUM_THREADS=1 $(BIN)/python -m trainer.demo

test: setup
	OMP_NUM_THREADS=1 MUJOCO_GL=egl $(BIN)/python -m pytest -q

bench: setup
	OMP_NUM_THREADS=1 $(BIN)/python -m benchmarks.run_all

clean:
	rm -rf processed/demo build *.egg-info
