# cpmpar: every target depends on `setup`, which is idempotent (a second run takes seconds).
SHELL      := /bin/bash
VENV       ?= .venv
PY         := $(VENV)/bin/python
NP         ?= 2
# Debian's petsc4py is found through PETSC_DIR unless petsc-dev's alternative is set.
export PETSC_DIR ?= /usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real
# OpenMPI refuses to run as root unless told; harmless for ordinary users.
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export OMPI_MCA_rmaps_base_oversubscribe := 1
export PYTHONUNBUFFERED := 1
MPIRUN     ?= mpirun --oversubscribe
PYTEST     := -m pytest -q -p no:cacheprovider

.PHONY: setup test test-serial test-mpi run check bench bench-peer validate jobscript-check clean help

help:
	@echo "make setup | test | run | check | bench | bench-peer | validate | jobscript-check | clean"

setup: $(VENV)/.cpmpar-setup
$(VENV)/.cpmpar-setup: setup.py requirements-test.txt tools/install_system_deps.sh
	tools/install_system_deps.sh
	[ -x $(PY) ] || /usr/bin/python3 -m venv --system-site-packages $(VENV)
	echo "import os; os.environ.setdefault('PETSC_DIR', '$(PETSC_DIR)')" > \
	  $$($(PY) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/00-cpmpar-petsc-dir.pth
	$(PY) -m pip install -q --disable-pip-version-check -e . -r requirements-test.txt
	$(PY) -c "import cpmpar.env; cpmpar.env.report()"
	touch $@

## Tests: the serial suite, then the MPI-marked tests on 2 ranks, then the uneven-decomposition ones on 3.
test: setup
	$(PY) $(PYTEST) tests
	$(MPIRUN) -n 2 $(PY) -m mpi4py $(PYTEST) --with-mpi -m mpi tests
	$(MPIRUN) -n 3 $(PY) -m mpi4py $(PYTEST) --with-mpi -m "mpi and uneven" tests

test-serial: setup
	$(PY) $(PYTEST) tests

## The main job: the seed's connected-tank sloshing case at the default (coarse) spacing.
run: setup
	$(MPIRUN) -n $(NP) $(PY) -m mpi4py drivers/slosh.py

bench: setup
	$(PY) bench/run_bench.py

## PySPH's own dam break against cpmpar on the same machine (installs PySPH into .venv-peer)
bench-peer: setup
	tools/install_system_deps.sh g++
	$(PY) bench/peer/run_peer.py --cfl 0.1 0.4

validate: setup
	$(PY) validation/run_validation.py

## Validate the main job's scene and print its particle counts and memory estimate.
check: setup
	$(PY) -m cpmpar check scenes/slosh_connected.toml

jobscript-check: setup
	$(PY) $(PYTEST) tests/test_jobscripts.py

clean:
	rm -rf out validate_out bench/tmp .pytest_cache
	find . -name __pycache__ -prune -exec rm -rf {} +
