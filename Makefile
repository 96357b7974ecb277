# comanip: every target builds what it needs from nothing on a fresh Debian 12 machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SYSDEPS_STAMP := .cache/sysdeps.stamp
# Debian packages: offscreen rendering for the simulator's snapshots and key frames (OSMesa),
# iproute2 (ip, tc) and iptables for the fault tests across network namespaces (iptables feeds
# the NFQUEUE delay line on kernels without sch_netem).
SYSDEPS := libosmesa6 libgl1 iproute2 iptables
PYTEST_ARGS ?=

.PHONY: venv sysdeps kernels test test-fast demo lint compose-test clean bench-croc

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,report,bench]'
	touch $(STAMP)

sysdeps: $(SYSDEPS_STAMP)

# The MPC's and the lidar's compiled loops (numba), compiled into its on-disk cache before any
# process needs them: seconds once, then a cache load.
KERNELS := from agents.mpc.kernels import compile_kernels as a; from sim.lidar import compile_kernels as b; from sim.driver import compile_kernels as c; from agents.perception_kernels import compile_kernels as d; a(); b(); c(); d()
kernels: venv
	$(PY) -c "$(KERNELS)"

$(SYSDEPS_STAMP):
	@mkdir -p .cache
	@missing=""; for p in $(SYSDEPS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi
	touch $(SYSDEPS_STAMP)

# The whole suite: unit, integration (real Zenoh, MuJoCo, processes) and e2e (the demo and
# Docker compose, which installs and starts its own Docker engine).
test: venv sysdeps kernels
	MUJOCO_GL=osmesa $(PY) -m pytest -q $(PYTEST_ARGS)

# Everything but the Docker compose test, for a quick local loop.
test-fast: venv sysdeps kernels
	MUJOCO_GL=osmesa $(PY) -m pytest -q -m "not compose" $(PYTEST_ARGS)

demo: venv sysdeps kernels
	MUJOCO_GL=osmesa $(VENV)/bin/comanip demo $(DEMO_ARGS)

# The compiled Crocoddyl peer of `comanip bench mpc` (bench/mpc_crocoddyl_cpp.py) against our SLQ
# on the bench's sampled problems; it makes .venv-croc and compiles its driver on first use.
bench-croc: venv kernels
	$(PY) -m bench.mpc_crocoddyl_cpp $(BENCH_CROC_ARGS)

compose-test: venv
	bash deploy/compose_test.sh

lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache runs .cache
