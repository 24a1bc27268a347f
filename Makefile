# canmon: two commands for a fresh machine.
#   make demo   set up .venv (runtime + matplotlib for the timeline) and run the demo
#   make test   set up .venv (runtime + train + dev + fleet extras) and run lint, types and tests
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip install -q --disable-pip-version-check -c constraints.txt

.PHONY: demo test test-slow test-vcan lint fuzz bench soak model residual campaign clean venv dev

$(VENV)/.runtime: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PIP) -e '.[plot]'
	touch $@

$(VENV)/.dev: $(VENV)/.runtime
	$(PIP) -e '.[train,dev,fleet]'
	touch $@

venv: $(VENV)/.runtime
dev: $(VENV)/.dev

demo: $(VENV)/.runtime
	$(VENV)/bin/canmon demo

lint: $(VENV)/.dev
	$(VENV)/bin/ruff check canmon tests tools
	$(VENV)/bin/mypy

test: lint
	$(PY) -m pytest -q -m "not slow" -n auto --dist loadfile

test-slow: $(VENV)/.dev
	$(PY) -m pytest -q -m slow

# the qemu vcan VM rig alone (tests/test_vcan_vm.py: real SocketCAN, minutes; skips with the reason where
# qemu or can-utils are missing), with the unit tests of its stage report
test-vcan: $(VENV)/.dev
	$(PY) -m pytest -q tests/test_vcan_vm.py

# the frame-intake properties of tests/test_fuzz.py with FUZZ_EXAMPLES examples per target (the two slow
# targets a fiftieth of them), a fixed seed and no per-test timeout; prints how every frame was accounted for
FUZZ_EXAMPLES ?= 20000
fuzz: $(VENV)/.dev
	CANMON_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(PY) -m pytest -q -s tests/test_fuzz.py --hypothesis-seed=0 --timeout=0

model: $(VENV)/.dev
	$(PY) tools/build/build_model.py

# 1,008 random faults and 10 fault-free hours through the monitor core; writes its section of docs/results.md
campaign: $(VENV)/.dev
	$(VENV)/bin/canmon campaign

bench: $(VENV)/.dev
	$(PY) tools/bench/bench.py

# the analytical-redundancy model models/canmon-residual.npz and its card (needs torch; ~17 min + ~10 min validation)
residual: $(VENV)/.dev
	$(PY) tools/build/build_residual.py

# 24 simulated hours through the monitor core (15-30 min); writes the Soak section of docs/benchmarks.md
soak: $(VENV)/.dev
	$(PY) tools/bench/soak.py --hours 24 --write docs/benchmarks.md

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
