# Two entry points for a fresh machine: `make demo` and `make test`. Each builds .venv if needed.
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -e '.[test]'
	touch $@

.PHONY: demo test offline bench clean
demo: $(VENV)/.installed
	$(VENV)/bin/fleet-sim offline config/scenarios/paper_keeping.toml --out $(OUT)/paper_keeping

offline: $(VENV)/.installed
	$(VENV)/bin/fleet-sim offline config/scenarios/paper_keeping.toml --out $(OUT)/paper_keeping
	$(VENV)/bin/fleet-sim offline config/scenarios/paper_splitting.toml --out $(OUT)/paper_splitting

test: $(VENV)/.installed
	$(PY) -m pytest -q

bench: $(VENV)/.installed
	$(PY) benchmarks/bench_decide.py

clean:
	rm -rf $(OUT) .pytest_cache
