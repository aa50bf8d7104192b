# Two commands set up everything on a fresh machine: `make demo` and `make test` (`make smoke`: the
# whole pipeline at the smallest scale).
VENV ?= .venv
PY := $(VENV)/bin/python
RCP := $(VENV)/bin/rcp
TASK ?= ur5
# empty: the CLI's default seeds (`SEEDS` in rcp_maniskill/config/choices.py)
SEEDS ?=
WORKERS ?= 2
# Where `make reproduce` keeps its demos and training runs (not committed: demos are re-collected,
# deterministically, when a training stage needs them; checkpoints let a stopped stage resume).
DEMOS ?= demos
RUNS ?= runs

.PHONY: install demo smoke test test-slow test-all reproduce clean-cache

install:
	bash scripts/setup.sh

# The real thing in minutes on 2 cores: the shipped weights of RcP and SSM (run seed 0) on the
# no-distractor cell and the self-distractor at every location, 10 paired episodes each, the
# contact sheet, and a table beside the committed 50-episode figures and the paper's
# (results/demo/<task>/demo.md).
demo: install
	$(RCP) demo --task $(TASK) --workers $(WORKERS)

# The whole pipeline at the smoke scale (collect -> train x3 -> grid -> report): a check that
# every step runs, not a result (the tests run the same steps).
smoke: install
	$(RCP) collect --task ur5 --profile smoke --out demos/smoke/ur5 --seed 0
	$(RCP) inspect demos/smoke/ur5
	for m in rcp ssm r3m; do $(RCP) train --task ur5 --method $$m --profile smoke --data demos/smoke/ur5 --out runs/smoke || exit 1; done
	$(RCP) eval --task ur5 --distractor all --loc all --profile smoke --runs runs/smoke --out results/smoke --workers $(WORKERS)
	$(RCP) report --results results/smoke --runs runs/smoke
	@echo "smoke table: results/smoke/ur5/table.md (smoke scale: a pipeline check, not a result)"

# The protocol of one task, as stages (`rcp reproduce`; `rcp status` lists them): each run does
# the next stages that fit BUDGET_MIN minutes (empty: all), skips those whose product is already
# under results/ (shipped weights, cells), and stops cleanly with the report written; the next run
# goes on from there. `make reproduce TASK=panda SEEDS=1 BUDGET_MIN=150`.
BUDGET_MIN ?=
reproduce: install
	$(RCP) reproduce --task $(TASK) $(if $(SEEDS),--seeds $(SEEDS)) --demos $(DEMOS) --runs $(RUNS) \
	  --results results --workers $(WORKERS) $(if $(BUDGET_MIN),--budget-min $(BUDGET_MIN))

# Two tiers: `make test` leaves out the tests marked slow (env grids, the wheel build, DDP,
# `rcp reproduce` end to end, the experiment scripts) to stay within 10 min on 2 cores;
# `make test-slow` runs only those, `make test-all` both. --durations: the slowest tests in every
# log, to see which belong in which tier.
test: install
	$(PY) -m pytest -q -m "not slow" --durations=12 tests

test-slow: install
	$(PY) -m pytest -q -m slow --durations=12 tests

test-all: install
	$(PY) -m pytest -q --durations=12 tests

clean-cache:
	rm -rf $${XDG_CACHE_HOME:-$$HOME/.cache}/rcp_maniskill
