# Developer entry points. `make setup` is idempotent: it rebuilds .venv/ only when
# requirements.txt changed since the last successful install.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.requirements-installed

# Blender's extension tool, shipped inside the bpy module.
BLENDER_EXT := $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py
# The wheels the manifest lists, for Blender's Python 3.11 (4.2-5.0) and 3.13 (5.1+).
WHEELS := $(shell sed -n 's|^ *"\./\(wheels/[^"]*\.whl\)".*|\1|p' blender_manifest.toml)
EMBREEX := embreex==4.4.0.post1
WHEEL_PYTHONS := 3.11 3.13
WHEEL_PLATFORMS := manylinux_2_28_x86_64 win_amd64 macosx_13_0_arm64 macosx_13_0_x86_64

.PHONY: setup test test-core test-blender test-parity test-packaging render wheels extension bench bench-quick clean

setup: $(STAMP)

$(STAMP): requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --disable-pip-version-check -q -r requirements.txt
	cp requirements.txt $(STAMP)

PYTEST := $(VENV)/bin/python -m pytest -q

test: setup
	$(PYTEST) tests

# One tier each (markers in pytest.ini; together they are `make test`). test-core collects
# tests/core only, as the other test modules import bpy.
test-core: setup
	$(PYTEST) -m core tests/core

test-blender: setup
	$(PYTEST) -m "blender and not parity and not packaging" tests

test-parity: setup
	$(PYTEST) -m parity tests

test-packaging: setup
	$(PYTEST) -m packaging tests

render: setup
	./vpl-render

# Downloads only when a wheel the manifest lists is missing.
wheels: setup
	@for wheel in $(WHEELS); do [ -f "$$wheel" ] && continue; \
	  for py in $(WHEEL_PYTHONS); do for platform in $(WHEEL_PLATFORMS); do \
	    $(VENV)/bin/pip download --disable-pip-version-check -q --no-deps --only-binary=:all: \
	      --python-version $$py --platform $$platform -d wheels $(EMBREEX) || exit 1; \
	  done; done; break; done
	@for wheel in $(WHEELS); do [ -f "$$wheel" ] || { echo "missing $$wheel (update blender_manifest.toml)"; exit 1; }; done

# One zip per platform in dist/, built by Blender's own extension tool.
extension: wheels
	$(VENV)/bin/python $(BLENDER_EXT) validate .
	mkdir -p dist
	$(VENV)/bin/python $(BLENDER_EXT) build --split-platforms --source-dir . --output-dir dist

clean:
	rm -rf out dist build

# Benchmarks against Cycles (bench/run.py; results in bench/results/README.md).
# Pass other scenes with SCENES="a.blend examples/b.py@320x240".
bench: setup
	$(VENV)/bin/python bench/run.py $(SCENES)

bench-quick: setup
	$(VENV)/bin/python bench/run.py --quick $(SCENES)

# Ours denoised (use_denoising) against Cycles + OIDN at equal wall time, 5 and 10 s, every
# benchmark scene at half size (bench/run.py --oidn-column; results in
# bench/results/oidn.md). 4096 spp references: a 1024 spp one differs from a 4096 spp one
# by a FLIP of 0.057 (CornellBox-Original at 160 px), most of what the renders compared
# differ by. About 10 min on 2 cores, plus ~5 min for each reference not yet cached.
.PHONY: bench-oidn
bench-oidn: setup
	$(VENV)/bin/python bench/run.py --oidn-column --ref-spp 4096 --budgets 5 10 --scale 0.5 $(SCENES)

# A 50-frame camera fly-through with Persistent Data off and on (time, memory per frame)
# and the flicker of each VPL distribution against Cycles (bench/animation.py; results in
# bench/results/animation.md). About 20 min on 2 cores, 5 min less once its reference is cached.
.PHONY: bench-animation
bench-animation: setup
	$(VENV)/bin/python bench/animation.py

# Viewport latency from an edit or an orbit to the first image, before / after Persistent
# Data (bench/viewport.py; results in bench/results/viewport.md). About 1 min on 2 cores.
.PHONY: bench-viewport
bench-viewport: setup
	$(VENV)/bin/python bench/viewport.py

# Full-export time of the largest shared scene and of a 1M-triangle textured scene, with a
# Sky Texture world baked by Cycles (cold, then from the disk and memory caches: no second
# bake) and an HDRI world evaluated in NumPy, cold and cached (bench/export_world.py; results
# in bench/results/export_world.md). About 2 min on 2 cores.
.PHONY: bench-export
bench-export: setup
	$(VENV)/bin/python bench/export_world.py

# Each stage's wall time, CPU time and CPU/wall on 1 and 2 threads for every benchmark
# scene, engine defaults and with local VPLs (bench/stages.py; results in
# bench/results/stages.md). About 20 min on 2 cores.
.PHONY: bench-stages
bench-stages: setup
	$(VENV)/bin/python bench/stages.py --time-limit 10 $(SCENES)

# A 1920x1080 interior with ~100k VPLs by stochastic lightcuts: render time and peak memory
# (bench/hd_interior.py; results in bench/results/hd_interior.md). About 13 min on 2 cores.
.PHONY: bench-hd
bench-hd: setup
	$(VENV)/bin/python bench/hd_interior.py

# Our engine at its defaults only (no limit, then time_limit 5, 10, 30, 60 s) against Cycles
# at equal wall time on every benchmark scene (bench/run.py --defaults; results in
# bench/results/defaults.md). SUBSET=1: Cornell-Original, door_ajar and area_lights_room only.
.PHONY: bench-defaults
bench-defaults: setup
	$(VENV)/bin/python bench/run.py --defaults $(if $(SUBSET),--subset) $(SCENES)

# The global gather's methods: one gather against the VPL count, 1k to 1M VPLs
# (bench/lightcuts.py; results in bench/results/lightcuts.md), about 15 min on 2 cores;
# whole renders of every benchmark scene at a quarter size by each method at equal time
# (bench/methods.py; results in bench/results/methods.md), about 40 min.
.PHONY: bench-lightcuts bench-methods
bench-lightcuts: setup
	$(VENV)/bin/python bench/lightcuts.py

bench-methods: setup
	$(VENV)/bin/python bench/methods.py $(SCENES)
