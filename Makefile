# modrobot_ros: every target sets up what it needs first (scripts/setup.sh is
# idempotent and takes a few seconds when nothing changed).
#   make setup            .venv/, requirements, colcon build into install/
#   make demo ARGS=...    run the demo (scripts/demo.sh, which needs no make)
#   make test ARGS=...    the test suite (scripts/test.sh; "no tests collected" fails)
#   make bench            every bench/*.py
#   make clean            remove everything setup made (.venv build install log)

SHELL := bash
.SHELLFLAGS := -euo pipefail -c
.DEFAULT_GOAL := test

# Each recipe line runs in its own shell: source the workspace environment first.
IN_ENV := . scripts/env.sh;

.PHONY: setup demo test bench clean

setup:
	bash scripts/setup.sh

demo:
	bash scripts/demo.sh $(ARGS)

test:
	bash scripts/test.sh $(ARGS)

bench: setup
	@$(IN_ENV) shopt -s nullglob; benches=(bench/[!_]*.py); \
	if [ "$${#benches[@]}" -eq 0 ]; then echo "make bench: no bench/*.py to run"; exit 0; fi; \
	for b in "$${benches[@]}"; do echo "== $$b"; python "$$b"; done

clean:
	rm -rf .venv build install log
