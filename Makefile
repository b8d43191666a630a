# One entry point for people and CI. Every target sets up .venv first when needed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# franka-sim (the FR3 protocol emulator) pins numpy 1.26.4 and mujoco<3.3: it gets its own venv
EMU_VENV  := .venv-franka-sim
EMU_STAMP := $(EMU_VENV)/.installed

.PHONY: setup demo test bench clean fr3-emulator-env fr3-emulator bench-bridge test-deep nightly

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,train]'
	touch $(STAMP)

setup: $(STAMP)

$(EMU_STAMP): fr3_bridge/emulator.py
	$(PYTHON) -m venv $(EMU_VENV)
	$(EMU_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(EMU_VENV)/bin/python -m pip install --quiet franka-sim==1.1.7
	$(EMU_VENV)/bin/python fr3_bridge/emulator.py build-mjcf --out $(EMU_VENV)/fr3_emulator.xml
	touch $(EMU_STAMP)

fr3-emulator-env: $(EMU_STAMP)

# franka-sim in the foreground on 127.0.0.1 (Ctrl-C stops it); then:
#   hil run scenarios/fr3_hypotrochoid.yaml --plant fr3 --robot-ip 127.0.0.1
fr3-emulator: $(EMU_STAMP)
	$(EMU_VENV)/bin/python fr3_bridge/emulator.py serve --host 127.0.0.1

demo: setup
	$(VENV)/bin/hil run scenarios/default.yaml

test: setup fr3-emulator-env
	$(PY) -m pytest -q

# the property tests with many more generated scenarios (a few minutes per 25 runs)
test-deep: setup
	HIL_HYPOTHESIS_PROFILE=deep $(PY) -m pytest -q tests/test_properties.py

# the nightly suite against its committed baseline; report in runs/suite-nightly-*/index.html
nightly: setup
	$(VENV)/bin/hil suite scenarios/nightly.yaml --jobs 2 --baseline scenarios/nightly.baseline.json

bench: setup
	$(PY) bench/loop.py

# FR3 bridge loop period, success rate and round trip over 30 s against franka-sim
bench-bridge: setup fr3-emulator-env
	$(PY) bench/bridge.py

clean:
	rm -rf $(VENV) $(EMU_VENV) runs .pytest_cache .hypothesis
