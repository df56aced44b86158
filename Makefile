# make demo: set up .venv, then run the main job.   make test: set up both venvs, run every test.
#
# Two venvs, because Ray RLlib pins gymnasium==1.2.2 and the project must also pass on the
# newest Gymnasium:
#   .venv        ".[plot,train,dev]", the newest Gymnasium; the RLlib tests skip there.
#   .venv-rllib  ".[plot,train,dev,rllib]", Gymnasium 1.2.2 + Ray: the whole suite again, with
#                the RLlib tests (about 6 min here on an empty numba cache, beside the main
#                venv's 4 on the other core).
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
RVENV  := .venv-rllib
RPY    := $(RVENV)/bin/python
RSTAMP := $(RVENV)/.installed

.PHONY: demo test test-main test-rllib test-rllib-all lint setup setup-rllib clean

setup: $(STAMP)

setup-rllib: $(RSTAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# The CPU wheel on this machine's disk; an unpinned torch pulls a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[plot,train,dev]"
	touch $(STAMP)

$(RSTAMP): pyproject.toml
	test -x $(RPY) || $(PYTHON) -m venv $(RVENV)
	$(RPY) -m pip install --quiet --upgrade pip
	$(RPY) -m pip install --quiet torch==2.13.0
	$(RPY) -m pip install --quiet -e ".[plot,train,dev,rllib]"
	touch $(RSTAMP)

demo: $(STAMP)
	$(PY) -m calt_env.baselines paper --out out/paper

# The two venvs are set up and tested side by side (one core each): about half the wall time.
test:
	$(MAKE) -j2 test-main test-rllib

test-main: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

# RLlib's pinned Gymnasium: every test, the RLlib ones included (test-rllib-all: the same,
# kept for the command it was).
test-rllib test-rllib-all: $(RSTAMP)
	$(RPY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) $(RVENV) .pytest_cache
