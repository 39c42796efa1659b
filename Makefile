# BA-GSAC: two commands for a new user: `make install && make up`, and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

# Unset, each takes the programs' own default (common/run/cli.py, DEFAULT_RUN: bagsac,
# moderate, highway-fast-v0, seed 42, 6,000 steps), the same for make and python -m.
METHOD ?=
LEVEL ?=
ENV ?=
SEED ?=
STEPS ?=
ACTORS ?= 2
ARGS ?=
RUN ?= $(shell cat runs/.current 2>/dev/null)
RESUME ?=
# `make up RESUME=<run id>` / `make train RESUME=<run id>` continue that run from its checkpoint;
# with STEPS= given as well, a finished serial run is extended to that many steps
START_FLAGS = $(if $(RESUME),--config runs/$(RESUME)/config.json --resume \
	$(if $(STEPS),--steps $(STEPS)),$(RUN_FLAGS))
RUN_FLAGS = $(if $(METHOD),--method $(METHOD)) $(if $(LEVEL),--level $(LEVEL)) \
	$(if $(ENV),--env $(ENV)) $(if $(SEED),--seed $(SEED)) $(if $(STEPS),--steps $(STEPS)) \
	$(if $(UPDATE),--set sac.update=$(UPDATE))
# UPDATE=compiled: the learner's update through torch.compile (sac.update; default manual)
UPDATE ?=

# numpy's AVX-512 loops round tan, arctan, arcsin and power otherwise than libm: without them
# numpy agrees with the compiled simulator bit for bit (common/env/fastsim/compiled.py), and
# every x86 machine follows the same trajectories; a value set outside make is kept
export NPY_DISABLE_CPU_FEATURES ?= $(if $(shell grep -m1 -ow avx512f /proc/cpuinfo 2>/dev/null),X86_V4)

GRID ?= smoke
JOBS ?= 1
RESULTS ?=

.PHONY: install test test-fast mutants up down status view train experiment report export eval transfer slurm bench bench-peer bench-highway-1.8.2 certs clean

# Idempotent and silent once installed; reinstalls when pyproject.toml changes, and rebuilds
# the compiled simulator when its source changes (where it cannot be built, one line says why).
CORE_STAMP := $(VENV)/.core-built
install: $(STAMP) $(CORE_STAMP)
	@:

$(CORE_STAMP): common/env/fastsim/core.cpp $(STAMP)
	@$(PY) -m common.env.fastsim.build --stamp $(CORE_STAMP)

$(STAMP): pyproject.toml constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install --quiet --disable-pip-version-check -e '.[test]' -c constraints.txt \
		> $(VENV)/pip.log 2>&1 \
		|| { cat $(VENV)/pip.log; echo "make install: pip failed (log: $(VENV)/pip.log)"; exit 1; }
	@$(PY) -c "import torch, zenoh, highway_env, rerun, msgpack"
	@touch $(STAMP)
	@echo "installed into $(VENV)"

# The import contracts of pyproject.toml (the layers of common/), ruff, then every test, on two
# workers: the tests on the bus (tests/conftest.py, ON_THE_BUS) one at a time on one of them.
test: install
	$(VENV)/bin/lint-imports --no-cache --no-logo
	$(VENV)/bin/ruff check --no-cache common services experiments bench tests mutants
	$(PY) -m pytest -q -n 2 --dist loadgroup --durations=15

# The tests not marked slow (no real cluster, no long training), on two workers as above.
test-fast: install
	$(VENV)/bin/lint-imports --no-cache --no-logo
	$(VENV)/bin/ruff check --no-cache common services experiments bench tests mutants
	$(PY) -m pytest -q -n 2 --dist loadgroup -m "not slow"

# Inject each bug of mutants/catalogue.py into a scratch copy and check the fast tests catch it.
mutants: install
	$(PY) -m mutants $(ARGS)

# The local cluster: router + learner + ensemble + ACTORS actors + eval actor, followed to the
# end of the run, e.g. `make up ACTORS=3 METHOD=gsac LEVEL=severe STEPS=50000`.
up: install
	$(PY) -m services.launcher up $(START_FLAGS) $(if $(RESUME),,--actors $(ACTORS)) $(ARGS)

down:
	$(PY) -m services.launcher down

status:
	$(PY) -m services.launcher status

# Open the current (or RUN=<id>) run in the rerun viewer: every process's .rrd merged into
# runs/<id>/view/<id>.rrd under the run's blueprint (rebuilt when a source changed; what is
# missing is said in one line); ARGS go to the viewer, e.g. ARGS="--renderer vulkan".
view:
	@test -n "$(RUN)" || { echo "no run: make up first, or make view RUN=<run id>"; exit 1; }
	@$(PY) -m common.telemetry.view runs/$(RUN) $(if $(ARGS),-- $(ARGS))

# One serial run of Algorithm 1 in one process, e.g. `make train METHOD=sac LEVEL=severe`.
train: install
	$(PY) -m services.serial $(START_FLAGS) $(ARGS)

# A named grid of runs (experiments/grids.py), skipping finished runs, e.g.
# `make experiment GRID=main JOBS=2`; `ARGS="--mode cluster"` runs each on the cluster.
experiment: install
	$(PY) -m experiments.sweep $(GRID) --jobs $(JOBS) $(ARGS)

# A grid as a Slurm array job of TASKS tasks, each sweeping its shard (experiments/slurm.py);
# deploy/slurm/check.sh checks the path against a single-node Slurm on this machine.
TASKS ?= 4
slurm: install
	$(PY) -m experiments.slurm $(GRID) --tasks $(TASKS) --submit $(ARGS)

# The paper's tables (Markdown + CSV) and plots (PNG), ours beside the paper's numbers, from
# everything under runs/, or from compact results with `make report RESULTS=results`.
report: install
	$(PY) -m experiments.report $(if $(RESULTS),--results $(RESULTS)) $(ARGS)

# Compact copies of finished runs (RUN=<id> or RUN="<id> <id>..."; default the current run)
# into results/ (or RESULTS=<dir>), small enough to commit.
export: install
	@test -n "$(RUN)" || { echo "no run: make export RUN=<run id>"; exit 1; }
	$(PY) -m experiments.export $(addprefix runs/,$(RUN)) --out $(or $(RESULTS),results)

# Score a trained policy (a run's or an export's policy.pt): RUN=runs/<id> or results/<id>,
# optionally LEVEL=severe EPISODES=20 SEED=0 VIDEO=out.mp4 ARGS="--set pomdp.occlusion_mode=markov".
EPISODES ?= 20
eval: install
	@test -n "$(RUN)" || { echo "no run: make eval RUN=<run or results dir>"; exit 1; }
	$(PY) -m experiments.evaluate $(RUN) --episodes $(EPISODES) $(if $(LEVEL),--level $(LEVEL)) \
		$(if $(SEED),--seed $(SEED)) $(if $(VIDEO),--video $(VIDEO)) $(ARGS)

# Each run's policy scored at every POMDP level (transfer.json, the report's transfer table):
# RUN="runs/<id> results/<id>..." (default every run and result with a policy.pt).
transfer: install
	$(PY) -m experiments.transfer \
		$(or $(RUN),$(patsubst %/policy.pt,%,$(wildcard runs/*/policy.pt results/*/policy.pt))) \
		--episodes $(EPISODES) $(ARGS)

# Simulation, update and training throughput (serial vs cluster), side by side in one run;
# writes bench-results/bench.json and bench.png, e.g. `make bench ARGS="--only sim"`.
bench: install
	$(PY) -m bench $(ARGS)

# The bench's peer row, EnvPool's C++ highway envs, in an environment of its own (.venv-peer):
# never a dependency of the project.
bench-peer:
	@test -x .venv-peer/bin/python || $(PYTHON) -m venv .venv-peer
	@.venv-peer/bin/python -m pip install --quiet --disable-pip-version-check \
		-r bench/peer-requirements.txt && echo "EnvPool installed into .venv-peer"

# The paper's highway-env, 1.8.2, stock, in an environment of its own (.venv-highway182) against
# the accelerated simulator (highway-env 1.12.1) on the same seeds and actions.
bench-highway-1.8.2: install
	@test -x .venv-highway182/bin/python || $(PYTHON) -m venv .venv-highway182
	@.venv-highway182/bin/python -m pip install --quiet --disable-pip-version-check \
		-r bench/highway182-requirements.txt
	$(PY) -m bench.highway_versions $(ARGS)

# Across machines: a CA, the router's and each service's certificate and credentials file, and
# the router config (mutual TLS, access control) under certs/ (git-ignored, keys mode 600),
# e.g. `make certs ACTORS=4 HOSTS="trainer.lan 10.0.0.5"`.
HOSTS ?=
certs: install
	$(PY) -m common.security.pki --out certs --actors $(ACTORS) $(addprefix --host ,$(HOSTS))

clean:
	rm -rf runs bench-results .pytest_cache
