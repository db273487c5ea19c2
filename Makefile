# The two commands a new user needs (see README.md): `make demo` and `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python
# torch threads in tests; 1 on a machine busy with other work
THREADS ?= 2
# One pytest temp root per checkout, so runs in two checkouts never prune each other's files.
PYTEST := OMP_NUM_THREADS=$(THREADS) $(PY) -m pytest -q -p no:cacheprovider --basetemp=.pytest-tmp
# the slowest tests are listed after each run, so a CI log shows where its time goes
DURATIONS := --durations=8

.PHONY: setup demo test test-slow test-all lint clean

setup:
	bash scripts/setup.sh

demo: setup
	$(PY) jobs/label_sequence.py --demo --out runs/demo

# The default suite: CPU only, deterministic, a few minutes on 2 cores.
test: setup
	$(PYTEST) $(DURATIONS)

# The heavier tests (full tiny training, real `ray job submit`, long scenes); CI runs them too.
test-slow: setup
	$(PYTEST) $(DURATIONS) -m slow

test-all: setup
	$(PYTEST) -m ""

lint: setup
	$(VENV)/bin/ruff check splatlabel pipeline jobs tests benchmarks

clean:
	rm -rf runs .pytest-tmp .pytest_cache

# The GPU lane: one prepared check of the CUDA path, a CPU dry run where CUDA is absent
# (benchmarks/gpu_check.py). On the device machine, which has no .venv: make gpu-check PY=python3
.PHONY: gpu-check
gpu-check:
	$(PY) benchmarks/gpu_check.py $(GPU_CHECK_ARGS)
