# One entry point for people and CI. Every target sets up .venv first when needed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo test bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(VENV)/bin/hil run scenarios/default.yaml

test: setup
	$(PY) -m pytest -q

bench: setup
	$(PY) bench/loop.py

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis
