# Two commands set up everything on a fresh machine: `make demo` and `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python
RCP := $(VENV)/bin/rcp
TASK ?= ur5
SEEDS ?= 0 1 2
WORKERS ?= 2
# Where `make reproduce` keeps its demos and training runs (not committed: demos are re-collected,
# deterministically, when a training stage needs them; checkpoints let a stopped stage resume).
DEMOS ?= demos
RUNS ?= runs

.PHONY: install demo test reproduce clean-cache

install:
	bash scripts/setup.sh

# The whole pipeline at the smoke scale (minutes on 2 cores): collect -> train x3 -> grid -> report.
demo: install
	$(RCP) render --grid --out results
	$(RCP) collect --task ur5 --profile smoke --out demos/smoke/ur5 --seed 0
	$(RCP) inspect demos/smoke/ur5
	for m in rcp ssm r3m; do $(RCP) train --task ur5 --method $$m --profile smoke --data demos/smoke/ur5 --out runs/smoke || exit 1; done
	$(RCP) eval --task ur5 --distractor all --loc all --profile smoke --runs runs/smoke --out results/smoke --workers $(WORKERS)
	$(RCP) report --results results/smoke --runs runs/smoke
	@echo "demo table: results/smoke/ur5/table.md (smoke scale: a pipeline check, not a result)"

# The protocol of one task, as job-sized stages (`rcp reproduce`; `rcp status` lists them): each
# run does the next stages that fit BUDGET_MIN minutes (empty: all), skips those whose product is
# already under results/ (shipped weights, cells), and stops cleanly with the report written.
# Commit results/ after each job. `make reproduce TASK=panda SEEDS=1 BUDGET_MIN=150`.
BUDGET_MIN ?=
reproduce: install
	$(RCP) reproduce --task $(TASK) --seeds $(SEEDS) --demos $(DEMOS) --runs $(RUNS) \
	  --results results --workers $(WORKERS) $(if $(BUDGET_MIN),--budget-min $(BUDGET_MIN))

# --durations: the slowest tests in every log, for keeping the suite within ~15 min on 2 cores
test: install
	$(PY) -m pytest -q --durations=12 tests

clean-cache:
	rm -rf $${XDG_CACHE_HOME:-$$HOME/.cache}/rcp_maniskill
