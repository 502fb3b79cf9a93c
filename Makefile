# The two commands of the README do all set-up on a fresh machine:
#   make render   renders the sample forest (frame 1) and prints where the frames are
#   make test     runs the whole test suite (what .ci/run runs)
PY ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.sylva-installed
TEST_STAMP := $(VENV)/.sylva-test-installed
PEER := .venv-peer
PEER_STAMP := $(PEER)/.sylva-peer-installed

.PHONY: render test test-fast sample schemas bench bench-peer bench-scale bench-farm fit-error-model clean

# sylva and what it runs on; the test extras (Mitsuba, SciPy, pytest, ruff: 300 MB, a third of
# the install) only for the targets that need them
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e .
	@# byte-compiled once here: where PYTHONDONTWRITEBYTECODE is set (as on these machines) every
	@# process would compile sylva's sources again (about 0.5 s a process: each test's subprocess)
	$(BIN)/python -m compileall -q pipeline plugins schemas > /dev/null
	@touch $(STAMP)

$(TEST_STAMP): $(STAMP)
	$(BIN)/python -m pip install -q -e ".[test]"
	@touch $(TEST_STAMP)

render: $(STAMP)
	$(BIN)/sylva render sample_stages/forest.usda --frames 1

# `sylva warm` first: every kernel compiled once, on both cores, before any test (on a fresh
# machine about 3.5 min; then a no-op), so no two test processes compile one kernel at once.
# Then two passes: the suite on both cores (pytest-xdist, a file per worker so module fixtures
# are made once), then the tests marked serial alone (a Dask cluster of two workers, timed recovery).
test: $(TEST_STAMP)
	$(BIN)/sylva warm
	$(BIN)/python -m pytest -q -p no:cacheprovider --durations=15 -n 2 --dist loadfile -m "not serial"
	$(BIN)/python -m pytest -q -p no:cacheprovider --durations=10 -m serial

test-fast: $(TEST_STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

# Rebuild the committed sample stages, then the detailed forest (192^3 trees, not committed).
sample: $(STAMP)
	$(BIN)/python sample_stages/build.py
	$(BIN)/python sample_stages/build.py --detailed

schemas: $(STAMP)
	cd schemas && ../$(BIN)/python -m pxr.Usd.usdGenSchema schema.usda .

# Blender Cycles on the frontier (benchmarks/peer_cycles.py): bpy, pyproject's `peer` extra, in a venv
# of its own (it brings its own numpy and about 1 GB), driven as a subprocess. bpy 5.0.1 needs Python 3.11.
$(PEER_STAMP): pyproject.toml $(STAMP)
	@test -x $(PEER)/bin/python || $(PY) -m venv $(PEER)
	$(PEER)/bin/python -m pip install -q $$($(BIN)/python -c 'import tomllib; print(" ".join(tomllib.load(open("pyproject.toml", "rb"))["project"]["optional-dependencies"]["peer"]))')
	@touch $(PEER_STAMP)

bench-peer: $(TEST_STAMP) $(PEER_STAMP)
	$(BIN)/python benchmarks/peer_cycles.py

# Each prints ratios measured side by side and writes benchmarks/results/*.json.
bench: $(TEST_STAMP)
	$(BIN)/python benchmarks/reference.py
	$(BIN)/python benchmarks/bake.py
	$(BIN)/python benchmarks/emit.py
	$(BIN)/python benchmarks/forest.py
	$(BIN)/python benchmarks/paper_tables.py
	$(BIN)/python benchmarks/compile.py
	$(BIN)/python benchmarks/frontier.py
	$(BIN)/python benchmarks/impostor_budget.py
	$(BIN)/python benchmarks/bake_light.py
	$(BIN)/python benchmarks/bake_march.py
	$(BIN)/python benchmarks/lights.py
	$(BIN)/python benchmarks/local_lights.py
	$(BIN)/python benchmarks/update_readme.py

# Refit the auto method's error model (plugins/impostor/error_model.json) from fresh renders and
# the forest benchmark's frames (about 30 minutes: the reference's near single-tree views are slow).
fit-error-model: $(TEST_STAMP)
	$(BIN)/python benchmarks/error_model.py
	$(BIN)/python benchmarks/update_readme.py

# The same shot here and on a local Dask cluster of 1 and 2 workers.
bench-farm: $(TEST_STAMP)
	$(BIN)/python benchmarks/farm.py
	$(BIN)/python benchmarks/update_readme.py

# Cost against forest size (long: a bake per forest, the reference's light pass grows with trees).
bench-scale: $(TEST_STAMP)
	$(BIN)/python benchmarks/scale.py
	$(BIN)/python benchmarks/update_readme.py

clean:
	rm -rf render .pytest_cache
