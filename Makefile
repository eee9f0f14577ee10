# festgp developer entry points. Every target creates/updates the project virtualenv itself.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.stamp-install

# DDS discovery stays on loopback for every ROS 2 process started from here.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 42
export MPLBACKEND := Agg
export OPENBLAS_NUM_THREADS := 1

.PHONY: venv test demo bench bench-ros lint format clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

# Two workers (one per core, tests grouped by file so module fixtures compile once), then the
# real-time tests alone, so their deadlines are not judged on a machine the other worker loads.
test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile -m "not serial" --durations=20
	$(PY) -m pytest -q -m serial || test $$? -eq 5  # 5: none collected (no rclpy here)

demo: $(STAMP)
	$(VENV)/bin/festgp demo --out out/demo

bench: $(STAMP)
	$(PY) bench/run.py --out bench/results

bench-ros: $(STAMP)
	$(PY) bench/ros_latency.py --minutes 10 --rates 20 50 --out bench/results

lint: $(STAMP)
	$(VENV)/bin/ruff check festgp tests bench experiments
	$(VENV)/bin/ruff format --check festgp tests bench experiments

format: $(STAMP)
	$(VENV)/bin/ruff format festgp tests bench experiments
	$(VENV)/bin/ruff check --fix festgp tests bench experiments

clean:
	rm -rf $(VENV) out bench/results .pytest_cache .ruff_cache
