# DemoBlend developer commands. `make demo` and `make test` bootstrap everything they need:
# one venv per Blender line, with the pinned bpy wheel and test tools.
#
#   make demo       headless demo on the shipped sample data -> out/demo.blend
#   make test       the test suite on the newest Blender (bpy 5.3, Python 3.13)
#   make test-lts   the test suite on Blender 4.5 LTS (bpy 4.5.4, Python 3.11)
#   make build      the per-platform extension zips in dist/ (wheels fetched, then checked)
#   make bench      benchmarks -> out/bench/*.json
#
# Override the interpreters on other machines, e.g. `make test PYTHON313=/usr/bin/python3.13`.

PYTHON313 ?= $(firstword $(wildcard $(HOME)/.pyenv/versions/3.13.*/bin/python3.13) python3.13)
PYTHON311 ?= $(firstword $(wildcard $(HOME)/.pyenv/versions/3.11.*/bin/python3.11) python3.11)
PYTEST_ARGS ?=

VENV := .venv/blender-5.3
VENV_LTS := .venv/blender-4.5
PY := $(VENV)/bin/python
PY_LTS := $(VENV_LTS)/bin/python

.PHONY: demo sample-rig test test-lts test-all build bench venvs clean

$(VENV)/.installed: tests/requirements/blender-5.3.txt tests/requirements/test-extra.txt
	rm -rf $(VENV)
	$(PYTHON313) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r $<
	touch $@

$(VENV_LTS)/.installed: tests/requirements/blender-4.5.txt tests/requirements/test-extra.txt
	rm -rf $(VENV_LTS)
	$(PYTHON311) -m venv $(VENV_LTS)
	$(PY_LTS) -m pip install --quiet --upgrade pip
	$(PY_LTS) -m pip install --quiet -r $<
	touch $@

venvs: $(VENV)/.installed $(VENV_LTS)/.installed

demo: $(VENV)/.installed
	$(PY) sample_rigs/demo.py --output out/demo.blend

sample-rig: $(VENV)/.installed
	$(PY) sample_rigs/build_sample_rig.py --output out/sample_rig.blend

test: $(VENV)/.installed
	$(PY) -m pytest $(PYTEST_ARGS)

test-lts: $(VENV_LTS)/.installed
	$(PY_LTS) -m pytest $(PYTEST_ARGS)

test-all: test test-lts

BLENDER_EXT = $(shell $(PY) -c "import bpy, os; print(os.path.join(bpy.utils.system_resource('SCRIPTS'), 'addons_core', 'bl_pkg', 'cli', 'blender_ext.py'))" 2>/dev/null)

build: $(VENV)/.installed
	$(PY) .ci/wheels.py fetch
	$(PY) $(BLENDER_EXT) validate .
	rm -rf dist && mkdir -p dist
	$(PY) $(BLENDER_EXT) build --source-dir . --output-dir dist --split-platforms
	$(PY) .ci/wheels.py check dist

bench: $(VENV)/.installed
	mkdir -p out/bench
	for script in tests/benchmarks/bench_*.py; do echo "== $$script"; $(PY) $$script || exit 1; done

clean:
	rm -rf out dist wheels .venv
