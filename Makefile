PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo sweep test bench clean bytecode

# The venv is rebuilt when pyproject.toml changes.
$(VENV): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first, exactly, so that no resolver step can reach for a CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	touch $(VENV)

# The package's bytecode, ahead of time: an editable install gets none from pip, and where
# PYTHONDONTWRITEBYTECODE is set (this machine) every process would compile our sources again,
# about 0.3 s per process (docs/benchmarks.md). Only what changed is compiled again.
bytecode: $(VENV)
	$(BIN)/python -m compileall -q boards dynamics nodes schema > /dev/null

# The fleet: plant, three board processes on a shared-memory ring, controller and
# linearizer over Zenoh, in lockstep; prints its summary and writes JSON.
demo: $(VENV) bytecode
	$(BIN)/vhfi fleet up deploy/bolt-id.toml --json out/demo/fleet.json

# A short version of the paper's sweep, in-process: a table, figures and JSON.
sweep: $(VENV) bytecode
	$(BIN)/vhfi experiment id --kp 100,500,1000,2000,5000 --modes zoh,interp --duration 2 --out out/sweep --json out/sweep/results.json

# Two pytest-xdist workers: on the 2-core VM the suite took 170-220 s so, against 280-310 s in one
# process (docs/benchmarks.md). TEST_WORKERS=0 runs it in one process.
TEST_WORKERS ?= 2

test: $(VENV) bytecode
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --durations=20

bench: $(VENV) bytecode
	$(BIN)/vhfi bench --json out/bench.json

clean:
	rm -rf $(VENV) out
