# Set-up and entry points. `make demo` and `make test` each do all set-up on a fresh
# machine: create .venv, install the project with its test extras, build the FMUs.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
INSTALLED := $(VENV)/.installed
FMU_DIR := build/fmus
FMU_STAMP := $(FMU_DIR)/.built
FMU_INPUTS := $(wildcard fmu_src/*.py fmu_src/*/*.py fmu_src/runtime/shim/* fmu_src/native/* fmu_src/native/*/* vehicle_models/*.py vehicle_models/*.c vehicle_models/csrc/* vehicle_models/data/* sbw_estimator/*.py sbw_estimator/data/* sbw_common/*.py)

.PHONY: all venv fmus test demo bench sweeps check lint clean

all: test

venv: $(INSTALLED)

$(INSTALLED): pyproject.toml setup.py vehicle_models/_kernels.c vehicle_models/_kernels_api.h vehicle_models/_pylist.h $(wildcard vehicle_models/csrc/*) \
              sim_harness/cosim/_stepper.c sim_harness/studies/_oracle.c $(wildcard sim_harness/studies/csrc/*)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

fmus: $(FMU_STAMP)

$(FMU_STAMP): $(INSTALLED) $(FMU_INPUTS)
	bash tools/ensure_win64_toolchain.sh
	$(BIN)/sbw-fusion build --dest $(FMU_DIR)
	touch $@

test: $(FMU_STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

# the paper's evaluation on the bench: results/paper/{report.md,report.json,metrics.csv,*.png,runs/}
demo: $(FMU_STAMP)
	@start=$$(date +%s%N); \
	$(BIN)/sbw-fusion paper --out results/paper; status=$$?; \
	ms=$$(( ($$(date +%s%N) - start) / 1000000 )); \
	echo "make demo: wall time $$((ms / 1000)).$$(printf %03d $$((ms % 1000))) s"; exit $$status

# every benchmark, side by side in one run: benchmarks/results/latest.{json,md}
bench: $(FMU_STAMP)
	$(BIN)/python benchmarks/run_all.py

# both robustness sweeps in full (216 and 300 runs; the test suite runs a seeded sample of each):
# results/sweeps/<name>/{report.md,metrics.parquet}; prints where the fusion wins
sweeps: $(FMU_STAMP)
	@for s in robustness robustness_linear; do \
	  $(BIN)/sbw-fusion sweep sweeps/$$s.toml --out results/sweeps/$$s || exit $$?; \
	  sed -n '/^## Where the fusion wins/,/^### /p' results/sweeps/$$s/report.md | sed '$$d'; \
	done

# the CI gate: every evaluation scenario's [acceptance] criteria, JUnit XML for the CI server
# (docs/ci.md); exit 1 if one fails
check: $(FMU_STAMP)
	$(BIN)/sbw-fusion check scenarios/evaluation --out results/check --junit results/check.xml

lint: $(INSTALLED)
	$(BIN)/ruff check .

clean:
	rm -rf build results
