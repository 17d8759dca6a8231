# Two commands on a fresh machine: `make demo` and `make test`. Each creates .venv itself and
# installs the exact versions of requirements/lock.txt (`make lock` re-resolves it).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
LOCK   := requirements/lock.txt
OUT    ?= results/demo
export MUJOCO_GL ?= egl

.PHONY: venv demo test lint bench lock clean

# The lock is for one Python minor version (its first line names it): stop early on another.
define CHECK_PYTHON
import sys
head = open(sys.argv[1]).readline()
want = head.split("(python ")[1].split()[0].rsplit(".", 1)[0]
have = "%d.%d" % sys.version_info[:2]
if have != want:
    sys.exit(f"{sys.argv[1]} is for python {want}, this is {have}: run make PYTHON=python{want}, or make lock")
endef
export CHECK_PYTHON

venv: $(STAMP)

# Every package at its locked version, then the project itself without resolving anything
# (setuptools and wheel come from the lock too, so nothing unpinned is fetched to build it).
$(STAMP): pyproject.toml $(LOCK)
	@$(PYTHON) -c "$$CHECK_PYTHON" $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -r $(LOCK)
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	$(PY) -m slungenv info --check-lock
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

# Re-resolve pyproject.toml's ranges (torch held by constraints.txt) in a clean venv and freeze
# the whole installed set, pip/setuptools/wheel included. Commit the result. Local version labels
# (torch's +cpu) are dropped: no public index serves them, and ==2.13.0 still matches the CPU
# wheel where one is at hand (PEP 440).
LOCKVENV := build/lock-venv
# `make lock LOCK_KEEP="-c requirements/lock.txt"` resolves only what is new (an added extra)
# and keeps every pin of the current lock.
LOCK_KEEP ?=
lock:
	rm -rf $(LOCKVENV)
	$(PYTHON) -m venv $(LOCKVENV)
	$(LOCKVENV)/bin/python -m pip install -q --upgrade pip setuptools wheel
	$(LOCKVENV)/bin/python -m pip install -q -c constraints.txt $(LOCK_KEEP) -e ".[rl,dev,dist]"
	mkdir -p $(dir $(LOCK))
	{ echo "# Exact versions of every package 'make venv' installs (python $$($(LOCKVENV)/bin/python -c 'import platform; print(platform.python_version(), platform.machine())'))."; \
	  echo "# Made by 'make lock' from pyproject.toml [rl,dev,dist] and constraints.txt; do not edit by hand."; \
	  $(LOCKVENV)/bin/python -m pip freeze --all --exclude slungenv | sed -E 's/^([^=]+==[^+]+)[+].*$$/\1/'; } > $(LOCK).tmp
	mv $(LOCK).tmp $(LOCK)
	rm -rf $(LOCKVENV)

clean:
	rm -rf $(VENV) results build *.egg-info
