# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
# torch==2.13.0 is installed FIRST: it is a CPU build on local disk, while an unpinned torch
# would pull a multi-GB CUDA build. torchvision is never installed (PyPI's build breaks beside it).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Meta-World (rosa.sim.metaworld) pins mujoco==3.3.0, but mink needs mujoco>=3.10: it is installed without its
# dependencies, beside our mujoco (its others, gymnasium, numpy, scipy and imageio, are ours already).
METAWORLD := metaworld==3.1.1
export MUJOCO_GL ?= egl
# mkdocs-material prints a banner about MkDocs 2.0 on every build otherwise.
export NO_MKDOCS_2_WARNING ?= 1

.PHONY: setup demo test lint docs bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[serve,lerobot,tensorboard,dev,docs]"
	$(BIN)/pip install -q --no-deps $(METAWORLD)
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/rosa demo --out outputs/demo

# Two test processes, one per CI core (each test runs torch on one thread; tests/conftest.py), a file to a process so
# that a module's fixtures are built once (in one process, `make test` took 892 s of CI's 15 minutes).
test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks docs/_hooks
	$(BIN)/ruff format --check src tests benchmarks docs/_hooks
	$(BIN)/mkdocs build --strict --quiet
	$(BIN)/python -m pytest tests -n 2 --dist loadfile --no-loadscope-reorder

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks docs/_hooks
	$(BIN)/ruff format --check src tests benchmarks docs/_hooks

# The documentation site: docs/ and the docstrings of src/rosa -> site/ (any warning fails the build).
docs: $(STAMP)
	$(BIN)/mkdocs build --strict

clean:
	rm -rf $(VENV) outputs .pytest_cache site
