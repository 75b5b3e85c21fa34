# PIP ROS 2: the two commands are `make demo` and `make test` (both run `make setup` first).
#
#   make setup   create/update .venv (Python 3.11): pinned wheels, pip_msgs (cmake), editable packages, ament layout
#   make test    setup, then pytest over test/ (strict: any skip is a failure)
#   make test-loaded  setup, then the same suite with one busy loop per core competing (timing check)
#   make demo    setup, then the demo (three nodes as processes + a synthetic IMU stream)
#   make bench   setup, then pip-bench all (kinematics, physics, pipeline per frame; the CPU in its header)
#   make params  regenerate config/*.yaml and the README parameter tables from the parameter specs
#   make clean   remove .venv, build/ and caches
#
# To use the environment in a shell afterwards:  source .venv/bin/activate
# (the activate script also exports AMENT_PREFIX_PATH=$PWD/.venv so ROS lookups find pip_msgs and our packages)

PYTHON ?= python3.11
VENV   := .venv
VPY    := $(VENV)/bin/python
PYTEST_ARGS ?=

.PHONY: setup test test-loaded demo bench params clean help

help:
	@sed -n '2,12p' Makefile | sed 's/^# \{0,1\}//'

setup:
	@$(PYTHON) tools/bootstrap.py --venv $(VENV) --python $(PYTHON)
	@echo "[setup] to use it in your shell: source $(VENV)/bin/activate   (sets AMENT_PREFIX_PATH=$(CURDIR)/$(VENV))"

test: setup
	PIP_TEST_STRICT=1 AMENT_PREFIX_PATH=$(CURDIR)/$(VENV) $(VPY) -m pytest test -rs -p no:cacheprovider $(PYTEST_ARGS)

test-loaded: setup
	VPY=$(VPY) tools/test_under_load.sh $(PYTEST_ARGS)

demo: setup
	AMENT_PREFIX_PATH=$(CURDIR)/$(VENV) $(VENV)/bin/pip-demo

bench: setup
	AMENT_PREFIX_PATH=$(CURDIR)/$(VENV) $(VENV)/bin/pip-bench all

params: setup
	AMENT_PREFIX_PATH=$(CURDIR)/$(VENV) $(VPY) -m pip_bringup_scripts.param_files

clean:
	rm -rf $(VENV) build demo_output .pytest_cache .hypothesis
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
	find . -name '*.egg-info' -type d -prune -exec rm -rf {} +
	find pip_kinematics pip_physics -name '*.so' -delete
