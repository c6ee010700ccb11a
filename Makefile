# Two entry points for a fresh machine: `make demo` and `make test`. Each builds .venv if needed.
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -e '.[test]'
	touch $@

.PHONY: demo test offline bench chromium clean
# The full emulated flight of the paper's §3.2 scenario: emulator, 5 companions, obstacles, Zenoh.
demo: $(VENV)/.installed
	$(VENV)/bin/fleet-sim run config/scenarios/paper_keeping.toml --out $(OUT)/paper_keeping_live --show

offline: $(VENV)/.installed
	$(VENV)/bin/fleet-sim offline config/scenarios/paper_keeping.toml --out $(OUT)/paper_keeping
	$(VENV)/bin/fleet-sim offline config/scenarios/paper_splitting.toml --out $(OUT)/paper_splitting

test: $(VENV)/.installed chromium
	$(PY) -m pytest -q

# The monitor's page is tested in a real headless browser: Debian's chromium.
chromium:
	@command -v chromium >/dev/null || (apt-get update -qq && apt-get install -y -qq chromium >/dev/null) \
	  || { echo "make test needs Debian's chromium for the browser test: sudo apt-get install chromium"; exit 1; }

bench: $(VENV)/.installed
	$(PY) benchmarks/bench_decide.py
	$(PY) benchmarks/bench_fleet.py

clean:
	rm -rf $(OUT) .pytest_cache
