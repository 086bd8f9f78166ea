# The two commands of the README: `make train` and `make test`. Each creates (or reuses) a local
# virtual environment in .venv, installs the package with its pinned dependencies, then runs.
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml | cksum | cut -d' ' -f1)
PRESET ?= strong
SEED   ?= 0
OUT    ?= runs/$(PRESET)-seed$(SEED)
# pytest worker processes for `make test` (pytest-xdist; 0 = one process). The suite is
# compile-bound and XLA compiles a program on one core, so two workers keep both cores busy.
TEST_WORKERS ?= 2

# `make train`: the recipe (preset `strong`, 3M env-steps, ~1.5 h on a core; its best snapshots within ~30-60 min);
# `make demo`: the 5-minute look (preset `demo`).
.PHONY: venv train demo test test-slow test-parallel bench bench-full bench-guard calibrate clean-venv

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	@rm -f $(VENV)/.installed-*; touch $(STAMP)

venv: $(STAMP)

train: $(STAMP)
	$(PY) -m experiments.cc4_train --preset $(PRESET) --seed $(SEED) --snapshot-every 150 --validate 20 --out $(OUT)

demo: $(STAMP)
	$(PY) -m experiments.cc4_train --preset demo --seed $(SEED) --out runs/demo-seed$(SEED)

test: $(STAMP)
	PYTHONUNBUFFERED=1 $(PY) -m pytest -q -n $(TEST_WORKERS) --durations=15

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

test-parallel: $(STAMP)
	$(PY) -m pytest -q -m multiprocess tests/test_parallel.py

# a few minutes on 2 cores: the headline configurations (bench-full: every configuration, ~45 min on 2 cores)
bench: $(STAMP)
	$(PY) -m experiments.bench.env --batches 1 2048 --out results/bench_env_quick.json
	$(PY) -m experiments.bench.agent --quick --out results/bench_agent_quick.json

# the working tree's simulator against the baseline revision named in results/bench_guard.json, timed
# in alternating processes on this machine; fails if more than 15 % slower (the paired ratio's CI below 1).
# After an intended speed change, commit, then `$(PY) -m experiments.bench.guard --update`.
# Unpinned, on every core, as users run the simulator; GUARD_PIN="taskset -c 1" pins both sides to one core.
GUARD_PIN ?=
bench-guard: $(STAMP)
	$(GUARD_PIN) $(PY) -m experiments.bench.guard --out results/bench_guard_last.json

bench-full: $(STAMP)
	$(PY) -m experiments.bench.env --out results/bench_env.json
	$(PY) -m experiments.bench.agent --out results/bench_agent.json

calibrate: $(STAMP)
	$(PY) -m experiments.studies.cc4_calibrate --policy sleep --episodes 200 --out results/calibrate_sleep.json
	$(PY) -m experiments.studies.cc4_calibrate --policy random --episodes 200 --out results/calibrate_random.json
	$(PY) -m experiments.studies.cc4_calibrate --policy random_unmasked --episodes 200 --out results/calibrate_random_unmasked.json

clean-venv:
	rm -rf $(VENV)
