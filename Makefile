# Two commands do everything on a fresh Debian machine with Python 3.11:
#   make run   - set up .venv and run the main job (the ROS 2 node answering a real plan request)
#   make test  - set up .venv with test extras and run the test suite
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python

.PHONY: run test bench venv clean
.DEFAULT_GOAL := run

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# Re-install only when the packaging changes; `pip install -e` keeps the sources live.
$(VENV)/.installed: $(PY) setup.py setup.cfg package.xml
	$(PY) -m pip install --quiet -e ".[test,plot,bench]"
	touch $@

venv: $(VENV)/.installed

run: venv
	$(VENV)/bin/illm-planner demo

test: venv
	$(PY) -m pytest -q test

bench: venv
	$(VENV)/bin/illm-planner bench-search

clean:
	rm -rf $(VENV) build install log *.egg-info
