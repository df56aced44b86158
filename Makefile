# make demo: set up .venv, then run the main job.   make test: set up every venv, run the tests.
#
# Three venvs, because Ray RLlib pins gymnasium==1.2.2 and BenchMARL torchrl < 0.12, and the
# project must also pass on the newest Gymnasium and TorchRL:
#   .venv        ".[plot,train,dev]", the newest Gymnasium, torchrl 0.14; the RLlib and
#                BenchMARL tests skip there.
#   .venv-rllib  ".[plot,train,dev,rllib]", Gymnasium 1.2.2 + Ray: the whole suite again, with
#                the RLlib tests (about 6 min here on an empty numba cache, beside the main
#                venv's 4 on the other core).
#   .venv-benchmarl  ".[plot,train,benchmarl]" + pytest, torchrl 0.11: the BenchMARL and
#                TorchRL-env tests only (the dev extra pins torchrl 0.14, which BenchMARL 1.5
#                does not import on).
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
RVENV  := .venv-rllib
RPY    := $(RVENV)/bin/python
RSTAMP := $(RVENV)/.installed
BVENV  := .venv-benchmarl
BPY    := $(BVENV)/bin/python
BSTAMP := $(BVENV)/.installed
# torch==2.13.0 and torchvision==0.28.0: BenchMARL's unpinned torchvision would pull CUDA torch
CPU    := .ci/constraints-cpu.txt

.PHONY: demo test test-main test-rllib test-rllib-all test-benchmarl lint setup setup-rllib \
	setup-benchmarl clean

setup: $(STAMP)

setup-rllib: $(RSTAMP)

setup-benchmarl: $(BSTAMP)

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

$(BSTAMP): pyproject.toml $(CPU)
	test -x $(BPY) || $(PYTHON) -m venv $(BVENV)
	$(BPY) -m pip install --quiet --upgrade pip
	$(BPY) -m pip install --quiet torch==2.13.0
	$(BPY) -m pip install --quiet -c $(CPU) -e ".[plot,train,benchmarl]" pytest pytest-timeout
	$(BPY) -c "import torch, sys; sys.exit(0 if torch.version.cuda is None else 'CUDA torch installed')"
	touch $(BSTAMP)

demo: $(STAMP)
	$(PY) -m calt_env.baselines paper --out out/paper

# The venvs are set up and tested two at a time (one core each): about half the wall time.
test:
	$(MAKE) -j2 test-main test-rllib test-benchmarl

test-main: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

# RLlib's pinned Gymnasium: every test, the RLlib ones included (test-rllib-all: the same,
# kept for the command it was).
test-rllib test-rllib-all: $(RSTAMP)
	$(RPY) -m pytest -q

# BenchMARL's torchrl 0.11: its tests, train.marl's, the normalization its learners train
# behind and the batched TorchRL env (also run on torchrl 0.14 in the other venvs).
test-benchmarl: $(BSTAMP)
	$(BPY) -m pytest -q tests/test_benchmarl.py tests/test_marl.py tests/test_normalization.py \
		tests/test_torchrl_env.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) $(RVENV) $(BVENV) .pytest_cache
