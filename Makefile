# The two commands a new user types: `make run` and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test browser lint format bench eval clean

$(STAMP): requirements.lock pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.lock
	$(PY) -m pip install -q --no-deps -e .
	# Type stubs for MuJoCo's compiled modules, so pyright sees mujoco.MjModel and friends.
	rm -rf typings && $(VENV)/bin/pybind11-stubgen mujoco -o typings --ignore-all-errors >/dev/null
	touch $(STAMP)

# Compile the real-time kernels into numba's cache (beside them) here, not at a start: after
# the install, and again whenever a kernel's source changes (a pull).
KERNELS := $(VENV)/.kernels
$(KERNELS): $(STAMP) $(wildcard server/kernels/*.py)
	$(PY) -m server.kernels
	touch $(KERNELS)

# SCHED_FIFO priority of the loop; refused without root or CAP_SYS_NICE, and the server says
# so. RT=0 runs it as a normal process.
RT ?= 10

run: $(KERNELS)
	$(PY) -m server --set loop.rt_priority=$(RT) $(ARGS)

test: browser $(KERNELS)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/pyright
	$(VENV)/bin/pytest -q --durations=15 $(PYTEST_ARGS)
	# The kernels again as plain Python (the same code, no JIT): they must agree.
	NUMBA_DISABLE_JIT=1 $(VENV)/bin/pytest -q -p no:cacheprovider tests/test_kernels.py

# The browser tests drive Debian's Chromium (only `make test` needs it, never `make run`):
# installed here when missing and we are root, otherwise stop at once with the command.
browser:
	@command -v chromium >/dev/null 2>&1 || test -x /usr/bin/chromium || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "make: installing Debian's chromium for the browser tests (apt-get, once)"; \
	    export DEBIAN_FRONTEND=noninteractive; \
	    apt-get update -qq && apt-get install -y -qq chromium >/dev/null || exit 1; \
	  else \
	    echo "make: the browser tests need Chromium; run: sudo apt-get install -y chromium" >&2; \
	    exit 1; \
	  fi; }

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: $(KERNELS)
	$(PY) bench/ik_speed.py

clean:
	rm -rf $(VENV) artifacts .pytest_cache
