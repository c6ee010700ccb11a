# Two entry points for a fresh machine: `make demo` and `make test`. Each builds .venv if needed.
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -e '.[test]'
	touch $@

.PHONY: demo demo-px4 lint test test-all test-fresh docs offline bench chromium containers image fleet clean
# The full emulated flight of the paper's §3.2 scenario: emulator, 5 companions, obstacles, Zenoh.
demo: $(VENV)/.installed
	$(VENV)/bin/fleet-sim run config/scenarios/paper_keeping.toml --out $(OUT)/paper_keeping_live --show

# The same flight shape on real PX4 SITL (one PX4 with its SIH quadcopter per vehicle, from
# PX4_SITL_DIR, default ../shared/px4-sitl): short_keeping, 5 vehicles for 25 s at v_max 8 (within
# PX4's default speed limits). Not paper_keeping: its 20 m/s needs PX4's speed limits at their
# maximum and its 50 s double the flight, while 5 PX4s and 5 companions already take about
# 110 % of this 2-core machine's 200 % (benchmarks/bench_px4_cpu.out.txt).
PX4_SITL_DIR ?= ../shared/px4-sitl
demo-px4: $(VENV)/.installed
	$(VENV)/bin/fleet-sim run config/scenarios/short_keeping.toml --px4-sitl $(PX4_SITL_DIR) --out $(OUT)/short_keeping_px4 --show

offline: $(VENV)/.installed
	$(VENV)/bin/fleet-sim offline config/scenarios/paper_keeping.toml --out $(OUT)/paper_keeping
	$(VENV)/bin/fleet-sim offline config/scenarios/paper_splitting.toml --out $(OUT)/paper_splitting

# ruff (pyproject's rules) over the code, mypy strictly over the core (companion/avoidance).
LINTED := companion sim tests benchmarks examples docs/hooks
lint: $(VENV)/.installed
	$(VENV)/bin/ruff check $(LINTED)
	$(VENV)/bin/mypy companion/avoidance

# Two pytest-xdist workers: one flies the real-time formation flights one after another (the
# "flights" group of tests/conftest.py: their tolerances were measured with the machine to
# themselves), the other runs everything else beside it: unit tests, single-emulator tests and
# the conformance suite (emulator and real PX4). `make test-all` adds the soak runs (-m slow).
PYTEST_WORKERS := -n 2 --dist loadgroup
test: $(VENV)/.installed chromium containers
	$(PY) -m pytest -q --durations=25 $(PYTEST_WORKERS)

test-all: $(VENV)/.installed chromium containers
	$(PY) -m pytest -q --durations=25 $(PYTEST_WORKERS) -m ''

# make test in a clone of the committed HEAD, with this machine's image, .venv, pip, numba and
# npm caches set aside (moved or redirected, never deleted; .ci/test-fresh says how).
test-fresh:
	.ci/test-fresh

# The monitor's page is tested in a real headless browser: Debian's chromium.
chromium:
	@command -v chromium >/dev/null || (apt-get update -qq && apt-get install -y -qq chromium >/dev/null) \
	  || { echo "make test needs Debian's chromium for the browser test: sudo apt-get install chromium"; exit 1; }

# The compose fleet is tested in containers: Debian's Docker engine and compose, and debootstrap
# for a base image where no registry answers (docker/engine.sh starts and stops dockerd).
# Nothing is installed when an engine already answers (docker/engine.sh status).
containers:
	@docker/engine.sh status >/dev/null 2>&1 \
	  || { command -v dockerd && command -v docker-compose && command -v debootstrap; } >/dev/null \
	  || (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq docker.io docker-compose debootstrap >/dev/null) \
	  || { echo "make test flies the compose fleet in containers: sudo apt-get install docker.io docker-compose debootstrap"; exit 1; }

# The one image of docker/compose.yaml (formation-companion:local). BASE=IMAGE picks the base;
# without a registry it is made from Debian packages. dockerd is started if none runs.
BASE ?=
image:
	FC_BASE=$(BASE) docker/engine.sh run docker/build.sh

# A whole mission in containers (router, emulator, companions, mission control): up until it is
# judged, then down; outputs in out/compose/$(SCENARIO)/.
SCENARIO ?= paper_keeping
fleet:
	SCENARIO=$(SCENARIO) OUT_DIR=$(abspath $(OUT))/compose docker/engine.sh run docker/fly.sh

# The documentation site into site/, strictly: any warning, or a link to a page or an anchor
# that does not exist, fails the build (a few seconds; `make test` builds it in tests/docs).
docs: $(VENV)/.installed
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

bench: $(VENV)/.installed
	$(PY) benchmarks/bench_decide.py
	$(PY) benchmarks/bench_fleet.py

clean:
	rm -rf $(OUT) site .pytest_cache
