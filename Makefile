# make demo: set up .venv, then run the main job.   make test: set up both venvs, run every test.
#
# Two venvs, because Ray RLlib pins gymnasium==1.2.2 and the project must also pass on the
# newest Gymnasium:
#   .venv        ".[plot,train,dev]", the newest Gymnasium; the RLlib tests skip there.
#   .venv-rllib  ".[plot,train,dev,rllib]", Gymnasium 1.2.2 + Ray: the tests of everything that
#                meets Gymnasium, PettingZoo or SB3, and the RLlib tests (make test-rllib-all:
#                the whole suite there; running it in make test too would pass 15 min here).
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
RVENV  := .venv-rllib
RPY    := $(RVENV)/bin/python
RSTAMP := $(RVENV)/.installed

RLLIB_TESTS := tests/test_gymnasium.py tests/test_pettingzoo_api.py tests/test_vec_env.py \
	tests/test_train.py tests/test_rllib.py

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

# RLlib's pinned Gymnasium: the Gymnasium / PettingZoo / SB3 surface and the RLlib tests.
test-rllib: $(RSTAMP)
	$(RPY) -m pytest -q $(RLLIB_TESTS)

test-rllib-all: $(RSTAMP)
	$(RPY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) $(RVENV) .pytest_cache
