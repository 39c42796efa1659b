# BA-GSAC: two commands for a new user: `make install && make up`, and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

METHOD ?= bagsac
LEVEL ?= mild
ENV ?= highway-fast-v0
SEED ?= 42
STEPS ?= 3000
ARGS ?=

.PHONY: install test train clean

# Idempotent and silent once installed; reinstalls when pyproject.toml changes.
install: $(STAMP)
	@:

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install --quiet --disable-pip-version-check -e '.[test]' > $(VENV)/pip.log 2>&1 \
		|| { cat $(VENV)/pip.log; echo "make install: pip failed (log: $(VENV)/pip.log)"; exit 1; }
	@$(PY) -c "import torch, zenoh, highway_env, rerun, msgpack"
	@touch $(STAMP)
	@echo "installed into $(VENV)"

test: install
	$(PY) -m pytest -q

# One serial run of Algorithm 1, e.g. `make train METHOD=sac LEVEL=severe STEPS=50000`.
train: install
	$(PY) -m services.serial --method $(METHOD) --level $(LEVEL) --env $(ENV) --seed $(SEED) \
		--steps $(STEPS) $(ARGS)

clean:
	rm -rf runs .pytest_cache
