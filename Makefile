# One command per job; each creates the virtual environment and installs what it needs.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
SOURCES := $(shell find natosc_ros sim_node config scripts -type f -not -name '*.pyc') \
           setup.py setup.cfg package.xml
STAMP := $(VENV)/.natosc_installed

.PHONY: install test test-slow test-all test-fast test-spatial lint faults identify identify-real-arm \
        identify-ideal identify-panda identify-realtime reproduce demo \
        bench bench-identify bench-no-reset bench-drive bench-figaroh clean

install: $(STAMP)

$(VENV)/.deps: requirements.txt requirements-test.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements-test.txt
	touch $@

# A real (not editable) install: pip install -e would skip data_files, and with them the
# ament index entry, config/ and the lib/natosc_ros executables that ros2 run looks for.
$(STAMP): $(VENV)/.deps $(SOURCES)
	$(PY) -m pip install --quiet --no-deps --force-reinstall .
	rm -rf build natosc_ros.egg-info
	touch $@

# The suite runs on every core (pytest-xdist, one test file per worker); the slow
# identifications run after it on their own: the 1 kHz wall-clock test needs a quiet machine.
XDIST := -n auto --dist loadfile

test: install
	$(PY) -m pytest -m 'not slow' $(XDIST)

# The lockstep identifications side by side; the wall-clock one alone after them, on a quiet
# machine (beside another identification its loop falls behind the arm's clock).
test-slow: install
	$(PY) -m pytest -m 'slow and not wallclock' $(XDIST)
	$(PY) -m pytest -m 'slow and wallclock'

test-all: test test-slow

test-fast: install
	$(PY) -m pytest -m 'not linter and not faults and not slow' $(XDIST)

test-spatial: install
	$(PY) -m pytest -m spatial

faults: install
	$(PY) -m pytest -m faults

lint: install
	$(PY) -m pytest -m linter

identify: install
	$(PY) scripts/identify.py

# The main job is the real-arm route: the real-arm preset, no reset, moves between poses.
identify-real-arm: identify

identify-panda: install
	$(PY) scripts/identify.py --arm panda

identify-ideal: install
	$(PY) scripts/identify.py --ideal

identify-realtime: install
	$(PY) scripts/identify.py --realtime

reproduce: install
	$(PY) scripts/reproduce.py

demo: install
	$(PY) scripts/demo.py

bench: install
	$(PY) bench/bench_sim.py

bench-identify: install
	$(PY) bench/bench_identify.py

bench-no-reset: install
	$(PY) bench/bench_no_reset.py

bench-drive: install
	$(PY) bench/bench_drive.py

# FIGAROH on the records bench-identify writes, in its own lean environment (no natosc_ros).
FIGAROH_VENV ?= .venv-figaroh
FIGAROH_PY := $(FIGAROH_VENV)/bin/python
RECORDS := results/records

$(FIGAROH_VENV)/.deps: requirements-figaroh.txt
	$(PYTHON) -m venv $(FIGAROH_VENV)
	$(FIGAROH_PY) -m pip install --quiet -r requirements-figaroh.txt
	touch $@

bench-figaroh: $(FIGAROH_VENV)/.deps
	$(FIGAROH_PY) bench/figaroh_baseline.py \
	    --record $(RECORDS)/panda_clean.npz config/panda_prior.urdf config/panda.urdf \
	    --record $(RECORDS)/panda_noisy.npz config/panda_prior.urdf config/panda.urdf \
	    --record $(RECORDS)/iiwa_clean.npz config/iiwa_prior.urdf config/iiwa.urdf \
	    --record $(RECORDS)/iiwa_noisy.npz config/iiwa_prior.urdf config/iiwa.urdf

clean:
	rm -rf $(VENV) build natosc_ros.egg-info results .pytest_cache
