# One entry point for people and CI. Every target sets up .venv first when needed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo test bench clean test-deep nightly

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,train]'
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(VENV)/bin/hil run scenarios/default.yaml

test: setup
	$(PY) -m pytest -q

# the property tests with many more generated scenarios (a few minutes per 25 runs)
test-deep: setup
	HIL_HYPOTHESIS_PROFILE=deep $(PY) -m pytest -q tests/test_properties.py

# the nightly suite against its committed baseline; report in runs/suite-nightly-*/index.html
nightly: setup
	$(VENV)/bin/hil suite scenarios/nightly.yaml --jobs 2 --baseline scenarios/nightly.baseline.json

bench: setup
	$(PY) bench/loop.py

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis
