# twsbr: the two commands of the README, and their parts.
#   make demo   -- set up a virtual environment and run the whole workflow on the bundled data
#   make test   -- set up everything the tests need (system packages too, when root) and run the suite

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
OUT    ?= demo-out
SEED   ?= 1

# System packages the tests need: the AVR toolchain and simulator, the
# Arduino core, and Chromium for the report's browser test.
SYSTEM_PACKAGES := gcc-avr avr-libc binutils-avr simavr libsimavr-dev arduino-core-avr arduino-mk arduino-builder \
                   libelf-dev pkg-config chromium

.PHONY: help venv system-deps node-deps demo test test-fast bench clean

help:
	@echo "make demo   - set up .venv and run the whole workflow on the bundled dataset (output in $(OUT)/)"
	@echo "make test   - set up everything the tests need and run the whole suite"
	@echo "make bench  - run the benchmarks in benchmarks/"

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip 'setuptools>=70.1' wheel
	$(PIP) install --quiet -e '.[test]'
	touch $@

venv: $(VENV)/.installed

# Installs the missing system packages when run as root (CI is root on
# Debian); otherwise prints the one command to run. Fails in CI if anything
# is still missing afterwards.
system-deps:
	@bash .ci/system-deps.sh $(SYSTEM_PACKAGES)

node-deps:
	@command -v node >/dev/null && command -v npm >/dev/null || { echo "error: node and npm are needed for the MCAP reader test (apt-get install nodejs npm)" >&2; exit 1; }
	@if [ -f tests/node/package.json ]; then \
	  cd tests/node && { [ -d node_modules ] || npm install --no-audit --no-fund --silent; }; \
	fi

demo: venv
	$(VENV)/bin/twsbr demo --out $(OUT) --seed $(SEED)

test: venv system-deps node-deps
	$(VENV)/bin/pytest -q

test-fast: venv
	$(VENV)/bin/pytest -q -m "not slow and not hardware"

# pyfuzzylite is a benchmark-only peer of bench_fuzzy.py; --no-deps keeps it
# from downgrading numpy.
bench: venv
	@$(PIP) install --quiet --no-deps pyfuzzylite
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build dist *.egg-info $(OUT)
