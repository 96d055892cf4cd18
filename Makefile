# The two commands of the README: `make demo` and `make test`.
# Both set up .venv (and the system library open3d needs) when missing.
PY := .venv/bin/python
DEMO_ARGS ?=

.PHONY: setup demo test

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) tools/run_sequence.py synthetic/town $(DEMO_ARGS)

test: setup
	$(PY) -m pytest -q tests

# Every benchmark of docs/results.md, rerun, and the page rewritten (hours on 2 cores):
# `tools/results_page.py --list` prints the commands, `--run SECTION` runs one section.
.PHONY: bench
bench: setup
	$(PY) tools/results_page.py --run
