# The front door: `make demo` and `make test` set up everything from nothing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl

.PHONY: demo test bench paper proto clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	# Byte-compile the project once: each of a run's processes then starts without compiling
	# it (an environment with PYTHONDONTWRITEBYTECODE never writes the caches itself).
	$(PY) -m compileall -q bus coordinator deploy modules physics
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/polybot run scenarios/g2_grow_arm.toml --transport zenoh --out runs/demo

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadgroup -m "not serial"
	$(PY) -m pytest -q -m serial

bench: $(STAMP)
	$(PY) bench/speed_goals.py
	$(PY) bench/realtime_factor.py
	$(PY) bench/transport_floor.py
	$(PY) bench/zenoh_burst.py
	$(PY) bench/physics_tick.py
	$(PY) bench/hardware_figures.py
	$(PY) bench/ik.py
	$(PY) bench/loop_latency.py
	$(PY) bench/medium_range.py
	$(PY) bench/eval_throughput.py
	$(PY) bench/process_memory.py
	$(PY) bench/eval_cluster.py
	$(PY) bench/mtls.py
	$(PY) bench/hosts.py
	$(PY) bench/replay_rate.py
	$(PY) bench/rerun_time.py

# The paper's results, reproduced: 100 trials of every shipped scenario (about half an hour).
paper: $(STAMP)
	$(VENV)/bin/polybot paper --trials 100 --readme README.md

# Regenerate the protobuf code after editing bus/proto/polybot.proto.
proto: $(STAMP)
	$(PY) -m pip install --quiet -e '.[dev]'
	cd bus/proto && ../../$(PY) -m grpc_tools.protoc -I. --python_out=. polybot.proto

clean:
	rm -rf $(VENV) runs .pytest_cache
