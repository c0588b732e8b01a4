# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: setup test lint typecheck unit demo simulate bench portable clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	# torch first and pinned: the CPU build of 2.13.0 is served locally; unpinned pulls CUDA
	$(BIN)/pip install --quiet --disable-pip-version-check torch==2.13.0
	$(BIN)/pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

lint: setup
	$(BIN)/ruff check .

typecheck: setup
	$(BIN)/mypy

unit: setup
	$(BIN)/pytest -q

test: lint typecheck unit

# the swarm flies the 3D course over MAVLink: SITL + one policy autopilot per UAV + the ground station.
# The pilots fly the shipped Course3D PPO policy (DEMO_POLICY=scripted: the scripted avoidance baseline);
# --compare-inprocess flies the same policy and seed in-process too and prints both metric sets side by side.
DEMO_POLICY ?= policies/shipped/course3d/ppo.onnx
demo: setup
	$(BIN)/swarm fly scenarios/course3d.toml --policy $(DEMO_POLICY) --speedup 6 --compare-inprocess

# the same course in-process (no MAVLink), with the obstacle-blind checkpoint pilot (flightsim/pilot.py)
simulate: setup
	$(BIN)/swarm simulate scenarios/course3d.toml

bench: setup
	$(BIN)/python bench/flightsim_step.py

# the suite on torch's default kernels and MKL's other code paths, and the SITL / client tests
# 5 times beside two busy processes (scripts/check_portable.sh; about an hour on 2 cores)
portable: setup
	PYTHON=$(BIN)/python scripts/check_portable.sh

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
