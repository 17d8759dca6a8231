# Two commands on a fresh machine: `make demo` and `make test`. Each creates .venv itself.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= results/demo
export MUJOCO_GL ?= egl

.PHONY: venv demo test lint bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e ".[rl,dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m slungenv demo --out $(OUT)

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadgroup

lint: $(STAMP)
	$(VENV)/bin/ruff check slungenv baselines train tests
	$(VENV)/bin/ruff format --check slungenv baselines train tests

bench: $(STAMP)
	$(PY) -m slungenv bench --out results/bench.json

clean:
	rm -rf $(VENV) results build *.egg-info
