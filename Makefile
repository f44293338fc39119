# racfmu: every target bootstraps .venv itself from nothing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: venv test demo fmus check bench lint clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

test: venv
	$(BIN)/ruff check fmu_src tests
	$(BIN)/python -m pytest -q

lint: venv
	$(BIN)/ruff check fmu_src tests

demo: venv
	$(BIN)/racfmu design

fmus: venv
	@echo "make fmus: the FMU build does not exist yet (issue 3)"; exit 1

check: venv
	@echo "make check: the compliance checks do not exist yet (issue 5)"; exit 1

bench: venv
	$(BIN)/python tests/bench/bench_design.py

clean:
	rm -rf build/*.fmu build/*.ssp build/report build/cross-check
