# racfmu: every target bootstraps .venv itself from nothing.
PYTHON ?= python3
# (when make started: make demo and make test say how long they took, set-up included)
START  := $(shell date +%s)
ELAPSED = t=$$(( $$(date +%s) - $(START) )); echo "make $@: $$((t / 60)) min $$((t % 60)) s"
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: venv test tools demo fmus check bench soak lint typecheck docs clean mutation mutation-full format c-tables

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

# what the tests need besides the venv, as Debian packages (they fail, not skip, without it
# under CI=true): a C compiler; valgrind (the native FMUs' heap); the cross compilers of the
# native FMUs' other platforms (win64 with mingw-w64, aarch64-linux) and what runs their
# programs here (wine64 for win64, qemu-user for aarch64); chromium and its driver (the
# reports opened in a real browser, tests/test_browser.py). Missing ones are installed with
# apt-get (as root, else with sudo).
TOOLS_PKGS := gcc valgrind cmake gcc-mingw-w64-x86-64 gcc-aarch64-linux-gnu libc6-dev-arm64-cross \
              wine64 qemu-user chromium chromium-driver \
              libxml2-dev libminizip-dev zlib1g-dev libsundials-dev bison flex
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

tools:
	@missing=""; for p in $(TOOLS_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	    command -v apt-get >/dev/null || { echo "make tools: install$$missing (Debian packages)" >&2; exit 1; }; \
	    echo "make tools: installing$$missing"; \
	    $(SUDO) apt-get install -y -q --no-install-recommends $$missing >/dev/null 2>&1 || \
	    { $(SUDO) apt-get update -q >/dev/null && \
	      $(SUDO) apt-get install -y -q --no-install-recommends $$missing >/dev/null; } || \
	    { echo "make tools: apt-get install$$missing failed" >&2; exit 1; }; \
	fi

test: tools venv fmus check
	$(BIN)/ruff check fmu_src tests
	$(BIN)/mypy
	$(BIN)/python -m pytest -q --durations=15
	@$(ELAPSED)

lint: venv
	$(BIN)/ruff check fmu_src tests
	@$(ELAPSED)

# the type checker on runtime/ and cosim/ (pyproject.toml [tool.mypy]); make test runs it
typecheck: venv
	$(BIN)/mypy

# the documentation as a static site: build/site/index.html (mkdocs, material theme; strict:
# a broken link or anchor is an error)
# the C in the style of .clang-format (tests/test_layout.py checks it)
format: venv
	$(BIN)/clang-format --style=file -i $$(git ls-files '*.c' '*.h')

# the C tables committed beside the models and the shim (fmu_src/c/README.md), made again
# from a build of the shipped model (after a change of an interface table)
c-tables: venv fmus
	$(BIN)/python -c "from racfmu.export.build import c_tables; \
	[p.write_text(t) for p, t in c_tables('build').items()]"

docs: venv
	NO_MKDOCS_2_WARNING=1 $(BIN)/python -m mkdocs build --strict
	@echo "make docs: build/site/index.html"

demo: venv fmus
	$(BIN)/racfmu design
	$(BIN)/racfmu reproduce build/native/ClosedLoop.ssp --out build/report
	@$(ELAPSED)

FMU_DEPS := $(shell find fmu_src -name '*.py' -o -name '*.c' -o -name '*.h' -o -name '*.j2' -o -name '*.css') $(wildcard ssp/*.ssd ssp/resources/*.ssv models/gtm_m08_30kft/*)

fmus: build/ClosedLoop.ssp

build/ClosedLoop.ssp: $(STAMP) $(FMU_DEPS)
	@command -v cc >/dev/null || command -v gcc >/dev/null || \
	    { echo "make: the FMUs' binary is compiled here: install a C compiler (gcc)" >&2; exit 1; }
	$(BIN)/racfmu build

check: venv fmus
	$(BIN)/racfmu check build

# BASELINE=DIR: also the per-step costs of the FMUs built in DIR (e.g. an older release)
bench: venv fmus
	$(BIN)/python tests/bench/bench_design.py
	$(BIN)/python tests/bench/bench_demo.py
	$(BIN)/python tests/bench/bench_cosim.py $(if $(BASELINE),--baseline $(BASELINE))
	$(BIN)/python tests/bench/bench_native.py
	$(BIN)/python tests/bench/bench_campaign.py

# 1 hour simulated at 1 ms with RSS sampled, and 500 instantiate/free cycles per FMU; a
# campaign of 10^5 cases x 1 s with the driver's RSS sampled (SOAK_CASES=N for fewer)
soak: venv fmus
	$(BIN)/python tests/bench/soak.py
	$(BIN)/python tests/bench/soak_campaign.py $(SOAK_CASES)

clean:
	rm -rf build/*.fmu build/*.ssp build/*.csv build/*.png build/report build/cross-check build/site

# mutmut over the equations, certificates, metrics and verdict rules (tests/mutation/run.py):
# only the mutants of functions changed since tests/mutation/baseline.json; -full: every one
mutation: venv
	$(BIN)/python tests/mutation/run.py
	@$(ELAPSED)

mutation-full: venv
	$(BIN)/python tests/mutation/run.py --full
	@$(ELAPSED)
