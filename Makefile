# fleetmap: `make demo` and `make test` are the two commands a new machine needs.
# Every dependency, runtime and dev, installs from the committed lock (requirements/*.txt,
# exact versions with hashes); `make lock` refreshes it, `make test-latest` tries the newest.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
LOCK   := requirements/dev.txt
# the venv is rebuilt from scratch when the lock changes (a package dropped from the lock
# must not linger), and the project re-installed when pyproject.toml changes
LOCKED := $(VENV)/.locked
STAMP  := $(VENV)/.installed
TOOLS  := .venv-tools
LATEST := .venv-latest
COMPILE = $(TOOLS)/bin/uv pip compile --quiet --universal --generate-hashes \
          --python-version 3.11 $(if $(UPGRADE),--upgrade)

.PHONY: test demo venv lint typecheck pytest bench lock test-latest clean

$(LOCKED): $(LOCK)
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --require-hashes -r $(LOCK)
	touch $(LOCKED)

$(STAMP): $(LOCKED) pyproject.toml
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

venv: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/pytest $(PYTEST_ARGS)

test: lint typecheck pytest

demo: $(STAMP)
	$(BIN)/fleetmap demo $(DEMO_ARGS)

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

# Refresh the lock: keeps today's pins where they still satisfy pyproject.toml and adds what
# is new; `make lock UPGRADE=1` moves everything to the newest versions allowed.
$(TOOLS)/bin/uv: requirements/tools.txt
	rm -rf $(TOOLS)
	$(PYTHON) -m venv $(TOOLS)
	$(TOOLS)/bin/python -m pip install --quiet --require-hashes -r requirements/tools.txt

lock: $(TOOLS)/bin/uv
	$(COMPILE) pyproject.toml requirements/build.in --extra dev --extra view -o requirements/dev.txt
	$(COMPILE) pyproject.toml requirements/build.in --extra pi -o requirements/robot.txt
	$(COMPILE) pyproject.toml requirements/build.in -o requirements/runtime.txt
	$(COMPILE) pyproject.toml requirements/build.in --extra view -o requirements/server.txt
	$(COMPILE) requirements/tools.in -o requirements/tools.txt

# The suite on the newest releases of everything (not in CI): the next upgrade is one command.
test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST)/bin/python -m pip install --quiet --upgrade -e '.[dev,view]'
	$(LATEST)/bin/ruff check .
	$(LATEST)/bin/mypy
	$(LATEST)/bin/pytest $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) $(TOOLS) $(LATEST) build *.egg-info .mypy_cache .pytest_cache .ruff_cache
