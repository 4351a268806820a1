# Each target creates .venv/ with a Python 3.12 interpreter on a fresh machine (LeRobot 0.6.1 needs 3.12;
# the default python3 here is 3.11), installs the project editable with its test extras, then runs.
# The first candidate that really runs 3.12 (a pyenv shim on the PATH may exist without working).
PYTHON312 ?= $(shell for c in $$(ls -d $$HOME/.pyenv/versions/3.12*/bin/python3.12 2>/dev/null) $$(command -v python3.12); do \
	"$$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null && { echo "$$c"; break; }; done)
VENV := .venv
PY := $(VENV)/bin/python
export HF_HUB_OFFLINE := 1
export HF_DATASETS_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1

.PHONY: venv demo test lint clean

$(VENV)/.installed: pyproject.toml
	@test -n "$(PYTHON312)" || { echo "No Python 3.12 interpreter found (set PYTHON312=...)"; exit 1; }
	test -x $(PY) || $(PYTHON312) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test]"
	touch $@

venv: $(VENV)/.installed

demo: venv
	$(PY) examples/demo.py --out demo_out

test: venv
	$(PY) -m pytest -q --durations=20 tests

lint: venv
	$(VENV)/bin/ruff check src tests benchmarks examples
	$(VENV)/bin/ruff format --check src tests benchmarks examples

clean:
	rm -rf $(VENV) demo_out
