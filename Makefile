# Two set-up commands on a fresh machine (see README.md):
#   make demo   creates .venv, installs recon-env, torch (its pin in constraints.txt, first), then
#               the train and marl extras (what the README's commands use, Ray aside), runs the
#               paper scenario, writes figures + summary
#   make test   adds the dev, rllib and docs extras (and, where it can, Debian's chromium for the
#               browser check), runs ruff, mypy (the simulator and task layers, configured in
#               pyproject.toml) and every test, on two pytest-xdist workers (tests that share a
#               module's fixture, and the Ray tests, each in one worker: tests/conftest.py);
#               the tests build the documentation site, check it in the browser and run the
#               README's and getting-started's commands
#   make test-fast  the tests not marked slow (pytest -m "not slow"; under a minute on 2 cores
#               with a warm numba cache: a test over about half a second is marked slow)
# Documentation:
#   make docs        builds the site into out/docs/html (Sphinx, warnings as errors)
#   make docs-check  builds it and loads pages in headless Chromium (screenshots: out/docs/)
#   make docs-deps   installs Debian's chromium if it is missing, when run as root with apt-get
#                    (otherwise it says so, and the browser test is skipped)
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt
OUT    ?= out/paper
SEED   ?= 0

DOCS_OUT ?= out/docs

.PHONY: demo test test-fast typecheck lint format clean venv docs docs-check docs-deps

$(VENV)/.created:
	$(PYTHON) -m venv $(VENV)
	touch $@

# Runtime install (editable, so the checkout is what runs).
$(VENV)/.installed: $(VENV)/.created pyproject.toml constraints.txt
	$(PIP) -e .
	touch $@

# torch first, at its pin in constraints.txt (the CPU build on this machine's disk; alone, so
# that stable-baselines3 and torchrl do not pull another build), then the train extra
# (stable-baselines3, tensorboard, rich) and the marl extra (TorchRL, TensorDict, BenchMARL).
$(VENV)/.train: $(VENV)/.installed
	$(PIP) torch
	$(PIP) -e ".[train,marl]"
	touch $@

# The dev extra (pytest, pytest-xdist, hypothesis, ruff, SuperSuit, mypy), the rllib extra
# (Ray RLlib), the stats extra (the statistics across training seeds) and the bench extra
# (MPE2 and JaxMARL, the peers of the benchmarks). rliable 1.2.0 pins arch < 8, which does
# not import under pandas 3, and id-marl-eval pins pandas 1.4.4: both go in without their
# pins (their other dependencies are in the stats extra and constraints.txt).
$(VENV)/.dev: $(VENV)/.train
	$(PIP) -e ".[dev,train,rllib,marl,stats,bench]"
	$(PIP) --no-deps rliable==1.2.0 id-marl-eval==0.0.4 colorcet==3.2.1 colorama==0.4.6
	touch $@

# The docs extra: Sphinx, furo, MyST, MathJax (served from the site) and playwright (drives
# Debian's chromium in the browser check).
$(VENV)/.docs: $(VENV)/.dev
	$(PIP) -e ".[docs]"
	touch $@

venv: $(VENV)/.installed

demo: $(VENV)/.train
	$(VENV)/bin/recon-env simulate --preset paper --seed $(SEED) --out $(OUT)
	@echo "Figures and summary.json written to $(OUT)/"

test: $(VENV)/.docs docs-deps
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(PY) -m mypy
	$(PY) -m pytest -q -n 2 --dist loadgroup

# The fast lane: every test not marked slow (the slow ones: over about half a second with a
# warm numba cache: training runs, subprocesses, fresh compiles, Ray, the docs build, the bare
# install), for the edit-test loop; a representative test of each area stays in it (the
# equations, the core, each entry point's API check, config validation). `make test` stays the
# full check.
test-fast: $(VENV)/.dev
	$(PY) -m pytest -q -m "not slow"

# The type check alone (the files and per-module settings: [tool.mypy] in pyproject.toml).
typecheck: $(VENV)/.dev
	$(PY) -m mypy

docs: $(VENV)/.docs
	$(PY) -m sphinx -b html -W --keep-going -q docs $(DOCS_OUT)/html
	@echo "Site written to $(DOCS_OUT)/html/index.html"

docs-check: docs docs-deps
	$(PY) docs/check_browser.py $(DOCS_OUT)/html --screenshots $(DOCS_OUT)/screenshots

# Guarded: only installs as root on a machine with apt-get (Debian), and only when missing.
docs-deps:
	@if command -v chromium >/dev/null 2>&1; then \
		echo "docs-deps: chromium is $$(command -v chromium)"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo "docs-deps: installing Debian's chromium for the browser check"; \
		apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium; \
	else \
		echo "docs-deps: chromium is missing and cannot be installed here (needs root and"; \
		echo "apt-get); install it to run the browser check, which is skipped without it"; \
	fi

lint: $(VENV)/.dev
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(VENV)/.dev
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .mypy_cache docs/_api docs/_generated
