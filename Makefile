# modrobot_ros: every target sets up what it needs first (scripts/setup.sh is
# idempotent and takes a few seconds when nothing changed).
#   make setup            .venv/, requirements, colcon build into install/
#   make demo ARGS=...    run the demo
#   make test             the test suite (pytest; "no tests collected" fails)
#   make bench            every bench/*.py
#   make clean            remove everything setup made (.venv build install log)

SHELL := bash
.SHELLFLAGS := -euo pipefail -c
.DEFAULT_GOAL := test

# Each recipe line runs in its own shell: source the workspace environment first.
IN_ENV := . scripts/env.sh;

# The demo command; `make demo ARGS=...` appends ARGS.
DEMO_CMD := modrobot_demo

.PHONY: setup demo test bench clean

setup:
	bash scripts/setup.sh

demo: setup
	$(IN_ENV) $(DEMO_CMD) $(ARGS)

# pytest exits 5 when it collected no tests: that is a failure here, not a pass.
test: setup
	@$(IN_ENV) rc=0; python -m pytest test -q $(ARGS) || rc=$$?; \
	if [ "$$rc" -eq 5 ]; then \
	    echo "make test: ERROR: pytest collected no tests (exit 5); expected tests under test/" >&2; \
	    exit 1; \
	fi; \
	exit "$$rc"

bench: setup
	@$(IN_ENV) shopt -s nullglob; benches=(bench/[!_]*.py); \
	if [ "$${#benches[@]}" -eq 0 ]; then echo "make bench: no bench/*.py to run"; exit 0; fi; \
	for b in "$${benches[@]}"; do echo "== $$b"; python "$$b"; done

clean:
	rm -rf .venv build install log
