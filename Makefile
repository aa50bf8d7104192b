# Two commands set up everything on a fresh machine: `make demo` and `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python
RCP := $(VENV)/bin/rcp

.PHONY: install demo test clean-cache

install:
	bash scripts/setup.sh

demo: install
	$(RCP) render --grid --out results
	$(RCP) collect --task ur5 --profile smoke --out demos/smoke/ur5 --seed 0
	$(RCP) inspect demos/smoke/ur5
	for m in rcp ssm r3m; do $(RCP) train --task ur5 --method $$m --profile smoke --data demos/smoke/ur5 --out runs/smoke || exit 1; done

test: install
	$(PY) -m pytest -q tests

clean-cache:
	rm -rf $${XDG_CACHE_HOME:-$$HOME/.cache}/rcp_maniskill
