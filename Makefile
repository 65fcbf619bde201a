# diverjax: `make train` and `make test` set up the environment on first use.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
PRESET ?= default
OUT    ?= runs/train_grid_$(PRESET)

.PHONY: setup lock train test demo bench clean ship-fig7 ship-bank-cpu ship-dives

# The shipped artefacts, each trained by today's code and shipped with its provenance
# (experiments.ship). checkpoints/bank_full is trained on a GPU (docs/gpu.md); bank_cpu, its
# 2-core CPU counterpart, here.
SHIP_RUNS ?= runs/ship

# constraints.txt pins every package to the versions the tests ran on; `make lock` rewrites it.
$(STAMP): pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install -q -U pip
	$(PY) -m pip install -q -c constraints.txt -e '.[dev]'
	@# offscreen rendering (dive filmstrips/videos) needs OSMesa on CPU machines
	@if ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then \
	  if [ "$$(id -u)" = 0 ]; then (apt-get update -qq && apt-get install -y -qq libosmesa6) >/dev/null 2>&1 \
	    || echo "warning: could not install libosmesa6; rendering will be unavailable"; \
	  else echo "note: install libosmesa6 (apt) for offscreen rendering"; fi; fi
	@# the viewer's browser test (tests/test_view.py) drives Debian's chromium through Playwright
	@if ! command -v chromium >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ]; then (apt-get update -qq && apt-get install -y -qq chromium chromium-driver) >/dev/null 2>&1 \
	    || echo "warning: could not install chromium; tests/test_view.py will fail"; \
	  else echo "note: install chromium (apt) for tests/test_view.py"; fi; fi
	touch $(STAMP)

setup: $(STAMP)

# Regenerate the pins from what .venv has now (keeps the comment lines at the top).
lock:
	{ grep '^#' constraints.txt; $(PY) -m pip freeze --exclude-editable | grep -iv '^diverjax'; } > constraints.txt.new
	mv constraints.txt.new constraints.txt
	touch $(STAMP)

train: setup
	$(PY) -m experiments.train_grid --preset $(PRESET) --out $(OUT)

test: setup
	$(PY) -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder --durations=40

demo: setup
	$(PY) -m experiments.plant_demo

bench: setup
	$(PY) -m experiments.bench

ship-fig7: setup
	$(PY) -m experiments.train_grid --preset fig7 --out $(SHIP_RUNS)/bank_fig7 --no-progress
	$(PY) -m experiments.ship $(SHIP_RUNS)/bank_fig7 checkpoints/bank_fig7

ship-bank-cpu: setup
	$(PY) -m experiments.train_grid --preset full_cpu --out $(SHIP_RUNS)/bank_cpu --no-progress
	$(PY) -m experiments.ship $(SHIP_RUNS)/bank_cpu checkpoints/bank_cpu

ship-dives: setup
	$(PY) -m experiments.train_dive --preset default --out $(SHIP_RUNS)/dives --no-progress
	$(PY) -m experiments.ship $(SHIP_RUNS)/dives checkpoints/dives

clean:
	rm -rf runs .pytest_cache
