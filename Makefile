# Two set-up commands on a fresh machine (see README.md):
#   make demo   creates .venv, installs recon-env, runs the paper scenario, writes figures + summary
#   make test   creates .venv, installs recon-env with the dev, train and rllib extras, runs the
#               tests
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt
OUT    ?= out/paper
SEED   ?= 0

.PHONY: demo test lint format clean venv

$(VENV)/.created:
	$(PYTHON) -m venv $(VENV)
	touch $@

# Runtime install (editable, so the checkout is what runs).
$(VENV)/.installed: $(VENV)/.created pyproject.toml constraints.txt
	$(PIP) -e .
	touch $@

# torch first, pinned (the CPU build on this machine's disk), then the dev, train, rllib and marl extras.
$(VENV)/.dev: $(VENV)/.installed
	$(PIP) torch==2.13.0
	$(PIP) -e ".[dev,train,rllib,marl]"
	touch $@

venv: $(VENV)/.installed

demo: $(VENV)/.installed
	$(VENV)/bin/recon-env simulate --preset paper --seed $(SEED) --out $(OUT)
	@echo "Figures and summary.json written to $(OUT)/"

test: $(VENV)/.dev
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(PY) -m pytest -q

lint: $(VENV)/.dev
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(VENV)/.dev
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
