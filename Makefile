# Two commands set up everything on a fresh machine: `make demo` and `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python
RCP := $(VENV)/bin/rcp
TASK ?= ur5
SEEDS ?= 0 1 2
WORKERS ?= 2
# Where `make reproduce` keeps its demos and training runs (~0.4 GB of demos per task, checkpoints):
# point both at a disk that outlives the machine, as the runs take days on 2 cores.
DEMOS ?= demos
RUNS ?= runs
# the stage log is committed (results/); the heartbeat of a running stage stays beside the runs
TIMED = HEARTBEAT_DIR=$(RUNS)/.wallclock scripts/timed.sh results/$(TASK)/wallclock.jsonl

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

# The cpu-profile reproduction of one task, one training seed at a time (train ssm and evaluate it
# without distractors, the same for rcp, check the gate, train r3m, then that seed's distractor grid
# and shift sweep), so a stopped run leaves whole seeds behind; every stage resumes, so rerun it
# after a stop (`rcp status` says where it stands). `make reproduce TASK=panda SEEDS=1` does one
# seed. `rcp gate` stops it (exit 3) before R3M and the grid when RcP or SSM reach < 80 % without
# distractors: a grid on policies that cannot reach is not a result.
reproduce: install
	$(TIMED) collect -- $(RCP) collect --task $(TASK) --profile cpu --out $(DEMOS)/$(TASK) --seed 0 --workers $(WORKERS)
	for s in $(SEEDS); do \
	  for m in ssm rcp; do \
	    $(TIMED) train_$$m -- $(RCP) train --task $(TASK) --method $$m --profile cpu --data $(DEMOS)/$(TASK) --out $(RUNS) --seed $$s || exit 1; \
	    $(TIMED) eval_none -- $(RCP) eval --task $(TASK) --distractor none --profile cpu --runs $(RUNS) --out results --seeds $$s --method $$m || exit 1; done; \
	  $(RCP) gate --task $(TASK) --results results --runs $(RUNS) --seeds $$s || exit 1; \
	  $(TIMED) train_r3m -- $(RCP) train --task $(TASK) --method r3m --profile cpu --data $(DEMOS)/$(TASK) --out $(RUNS) --seed $$s || exit 1; \
	  $(TIMED) eval_none -- $(RCP) eval --task $(TASK) --distractor none --profile cpu --runs $(RUNS) --out results --seeds $$s || exit 1; \
	  $(TIMED) eval_grid -- $(RCP) eval --task $(TASK) --distractor all --loc all --profile cpu --runs $(RUNS) --out results --seeds $$s --workers $(WORKERS) || exit 1; \
	  $(TIMED) eval_shift -- $(RCP) eval --task $(TASK) --shift-sweep --profile cpu --runs $(RUNS) --out results --seeds $$s --workers $(WORKERS) || exit 1; \
	done
	for k in self franka plant; do \
	  $(RCP) explain --task $(TASK) --run $(RUNS)/$(TASK)/rcp/seed$(firstword $(SEEDS)) --distractor $$k --loc back_left \
	    --out results/$(TASK)/explain_$$k.png || exit 1; done
	$(RCP) report --results results --runs $(RUNS)
	@echo "tables: results/$(TASK)/table.md, results/$(TASK)/shift.md; wall-clock split: results/$(TASK)/benchmark.md"

test: install
	$(PY) -m pytest -q tests

clean-cache:
	rm -rf $${XDG_CACHE_HOME:-$$HOME/.cache}/rcp_maniskill
