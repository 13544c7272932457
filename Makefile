# The two commands: `make sitl` flies the whole SITL stack, `make test` runs the test suite.
# Both create .venv and install the project first, from nothing but Python 3.11.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: sitl sitl-px4 test test-unit test-integration test-flight lint bench setup clean wheels image

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

sitl: $(STAMP)
	$(VENV)/bin/flightstack sitl $(ARGS)

# The same flight on real PX4 SITL (SIH), then PX4's own position hold of the same mission, side
# by side on SIH's ground truth. PX4 comes from FLIGHTSTACK_PX4_SITL (a PX4 SITL build folder with
# bin/px4 and etc/, or a px4-sitl launcher), started on a free instance and stopped after.
sitl-px4: $(STAMP)
	@test -n "$$FLIGHTSTACK_PX4_SITL" || { echo "make sitl-px4: set FLIGHTSTACK_PX4_SITL to a PX4 SITL build folder (bin/px4, etc/) or a px4-sitl launcher" >&2; exit 2; }
	$(VENV)/bin/flightstack sitl --profile px4 $(ARGS)

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest $(PYTEST_ARGS)

# The tiers (tests/conftest.py): unit (pure cores, one process, no PX4 whatever the environment;
# ~30 s), integration (real service processes), flight (whole flights: sim and real PX4).
test-unit: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q tests/unit $(PYTEST_ARGS)

test-integration: $(STAMP)
	$(PY) -m pytest tests/integration $(PYTEST_ARGS)

test-flight: $(STAMP)
	$(PY) -m pytest tests/flight $(PYTEST_ARGS)

# The container image (compose.yaml): its Python packages only from a wheelhouse built here, through
# this machine's own pip configuration; its base pulled, or made with debootstrap where no registry
# answers (docker/build-image).
WHEELS := docker/wheels
$(WHEELS)/.built: pyproject.toml $(STAMP)
	find $(WHEELS) -name '*.whl' -delete
	$(PY) -m pip wheel --quiet --wheel-dir $(WHEELS) . hatchling 2>&1 | grep -v "^WARNING: Location" || true
	rm -f $(WHEELS)/flightstack-*.whl
	ls $(WHEELS)/*.whl >/dev/null
	touch $@

wheels: $(WHEELS)/.built

image: $(WHEELS)/.built
	docker/build-image

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
