PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo sweep test bench clean

# The venv is rebuilt when pyproject.toml changes.
$(VENV): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first, exactly, so that no resolver step can reach for a CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	touch $(VENV)

# The fleet: plant, three board processes on a shared-memory ring, controller and
# linearizer over Zenoh, in lockstep; prints its summary and writes JSON.
demo: $(VENV)
	$(BIN)/vhfi fleet up deploy/bolt-id.toml --json out/demo/fleet.json

# A short version of the paper's sweep, in-process: a table, figures and JSON.
sweep: $(VENV)
	$(BIN)/vhfi experiment id --kp 100,500,1000,2000,5000 --modes zoh,interp --duration 2 --out out/sweep --json out/sweep/results.json

test: $(VENV)
	$(BIN)/python -m pytest -q

bench: $(VENV)
	$(BIN)/vhfi bench --json out/bench.json

clean:
	rm -rf $(VENV) out
