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
