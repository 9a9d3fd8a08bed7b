# Two commands: `make run` (set up + the showcase: three conditions side by side) and `make test` (set up + the whole suite).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
RUN_STAMP := $(VENV)/.installed-run

.PHONY: run test bench reproduce install clean-venv

# what the showcase needs: the package and its own dependencies (no test tools, cluster
# launchers or the Mario emulator, whose build takes most of a full install's time)
$(RUN_STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .
	@touch $(RUN_STAMP)

# everything: the test tools, the sweep launchers (joblib, submitit, Ray) and Mario
$(STAMP): $(RUN_STAMP) scripts/install_mario.sh
	$(PY) -m pip install -q -e '.[dev,sweep]'
	bash scripts/install_mario.sh $(PY)
	@touch $(STAMP)

install: $(STAMP)

# The showcase (introspective_dqn/showcase.py): Q(λ), introspective Q(λ) and introspective Q(λ)
# + the 10 shipped demos on CartPole, 10 seeds x 100 episodes each, two conditions at a time;
# prints a table (final mean, IQM, 95 % CI, Welch p vs Q(λ)) and writes learning curves (~1-2 min).
# Options through ARGS, e.g. make run ARGS="--seeds 16 --episodes 150 --out runs/my_showcase";
# one training run by hand: python -m introspective_dqn.train ... (README, Running).
RUN_ARGS ?=

run: $(RUN_STAMP)
	$(PY) -m introspective_dqn.showcase $(RUN_ARGS) $(ARGS)

# both cores (pytest-xdist; tests sharing a module-scoped run stay on one worker: loadgroup);
# the slowest tests are listed at the end
test: $(STAMP)
	$(PY) -m pytest -q -n auto --dist loadgroup --durations=15 $(ARGS)

# Paper-scale CartPole figures + reduced Mario presets, analysed into docs/figures/ (hours).
reproduce: $(STAMP)
	$(PY) scripts/reproduce.py $(ARGS)

bench: $(STAMP)
	$(PY) benchmarks/bench_q_lambda.py
	$(PY) benchmarks/bench_potential.py

clean-venv:
	rm -rf $(VENV)
