# Entry points of the repository. From a fresh clone, `make demo` and `make test` do the whole set-up.
# The ROS environment of every recipe comes from one place: scripts/ros_env.sh (via scripts/with_ros_env.sh).

SHELL := bash
.SHELLFLAGS := -euo pipefail -c
.DEFAULT_GOAL := help
.DELETE_ON_ERROR:

# Discovery traffic must never leave this machine (scripts/ros_env.sh sets it too, for non-make callers).
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

PYTHON ?= python3.11
DEMO_OUT ?= out/demo/
BENCH_OUT ?= out/bench/
PYTEST_ARGS ?=
COLCON_ARGS ?=

RUN := scripts/with_ros_env.sh
# The words of an *_ARGS value, given to the program as separate arguments: the value reaches scripts/run_args.py
# as one single-quoted word and is split there as the shell splits words (quotes honoured), but never run by
# the recipe's shell, so a `;` in PLAN_ARGS="--bases=0.02,0,0;0,-0.03,0.01" is the program's, not a new command.
WITH_ARGS = scripts/run_args.py '$(subst ','\'',$(1))'

# The venv is (re)installed when the content of what defines it changes: the stamp's name is its hash, so a
# checkout that only touches mtimes does not reinstall, and a deleted .venv takes its stamp with it.
# requirements/dev.txt includes runtime.txt (what the nodes need; the Dockerfiles install it alone:
# REQUIREMENTS=requirements/runtime.txt); requirements.txt only names dev.txt, for one release.
SETUP_INPUTS := requirements/runtime.txt requirements/dev.txt requirements/constraints.txt \
                scripts/setup_venv.sh scripts/fix_wheel_cmake_paths.py
REQUIREMENTS ?= requirements/dev.txt
SETUP_HASH := $(shell cat $(SETUP_INPUTS) | sha256sum | cut -c1-16)
VENV_STAMP := .venv/.stamp-$(SETUP_HASH)

# The workspace is rebuilt when a source file under ros_ws/src changes, or one is added or removed (the
# file list is rewritten only when it differs, so its mtime marks a change of the set).
WS_SOURCES := $(shell find ros_ws/src -type f -not -path '*/__pycache__/*' -not -name '*.pyc' \
                -not -path '*.egg-info/*' -not -name '*~' 2>/dev/null | LC_ALL=C sort)
WS_SOURCE_LIST := ros_ws/build/.source-list
BUILD_STAMP := ros_ws/install/.stamp-build

.PHONY: help setup venv build test test-fast lint demo bench plan graph scene scene-build plan-client clean distclean FORCE

help:
	@echo "make demo    set up if needed, then run the demo (output in DEMO_OUT=$(DEMO_OUT))"
	@echo "make test    set up if needed, then ruff check and the pytest suite (PYTEST_ARGS=...)"
	@echo "make test-fast   set up if needed, then the tests that start no process and are not slow (no lint)"
	@echo "make setup   .venv (Python 3.11, pinned ROS 2 Jazzy wheels; requirements/dev.txt) + colcon build of ros_ws/"
	@echo "make lint    ruff check . and mypy (core/, planning/, bag/)"
	@echo "make bench   scripts/bench.py, output in BENCH_OUT=$(BENCH_OUT)"
	@echo "make plan    offline plan of the built-in scene (no ROS graph; PLAN_ARGS=...)"
	@echo "make graph   run planner + 2 simulators + scorer in the foreground (Ctrl-C stops; NAMESPACE=/or2: in that"
	@echo "             namespace, and make scene / plan-client the same NAMESPACE talk to it)"
	@echo "make scene   publish the built-in scene (replay bags/nephrectomy_scene) to a running graph"
	@echo "make scene-build   the clinical example's scene in SCENE_OUT=$(SCENE_OUT) (SCENE_BUILD_ARGS=...)"
	@echo "make demo SCENE=DIR   the demo on any scene directory (published by the scene_publisher node)"
	@echo "make plan-client   call PlanIncision on a running graph (CLIENT_ARGS=..., e.g. --record)"
	@echo "make clean   remove build outputs (keeps .venv); make distclean also removes .venv"

setup: $(BUILD_STAMP)

venv: $(VENV_STAMP)

$(VENV_STAMP):
	PYTHON=$(PYTHON) REQUIREMENTS=$(REQUIREMENTS) scripts/setup_venv.sh .venv
	rm -f .venv/.stamp-*
	touch $@

$(WS_SOURCE_LIST): FORCE
	@mkdir -p $(@D)
	@printf '%s\n' $(WS_SOURCES) > $@.tmp
	@if cmp -s $@.tmp $@; then rm -f $@.tmp; else mv -f $@.tmp $@; fi

$(BUILD_STAMP): $(VENV_STAMP) $(WS_SOURCE_LIST) $(WS_SOURCES) scripts/build_ws.sh scripts/ros_env.sh
	scripts/build_ws.sh $(COLCON_ARGS)
	$(WARM_FAST_ENGINE)
	touch $@

# Compile the fast engine's numba kernels once into their cache (keyed on the kernels' content, not their path:
# core/kernels/cache.py), then load them from the source tree (pytest imports it) to show it shares the cache, so
# no node or test pays the compile on its first rollout.
WARM_FAST_ENGINE = $(RUN) python -m incision_planner.core.kernels && \
	cd ros_ws/src/incision_planner && $(abspath scripts/with_ros_env.sh) python -m incision_planner.core.kernels

# Forces a colcon build even when nothing changed.
build: $(VENV_STAMP)
	scripts/build_ws.sh $(COLCON_ARGS)
	$(WARM_FAST_ENGINE)
	touch $(BUILD_STAMP)

# mypy runs outside the ROS environment's PYTHONPATH, so it checks the sources (pyproject.toml: [tool.mypy]).
lint: $(VENV_STAMP)
	$(RUN) ruff check .
	env -u PYTHONPATH .venv/bin/mypy

test: setup lint
	$(RUN) pytest tests $(PYTEST_ARGS)

# The tests that start no node, graph or subprocess and are not slow (the markers: pyproject.toml); colcon's
# package test (ros_ws/src/incision_planner/test/test_repository_pure.py) runs the same selection.
FAST_TESTS := not graph and not slow and not setup_from_scratch
test-fast: setup
	$(RUN) pytest tests -m "$(FAST_TESTS)" $(PYTEST_ARGS)

# SCENE=DIR plans that scene directory (e.g. one `make scene-build` wrote) instead of the built-in one.
SCENE ?=
demo: setup
	scripts/demo.sh $(DEMO_OUT) $(if $(SCENE),--scene $(SCENE))

# The scene of the shipped clinical example (label map + markups + ITK transform), as the README shows it.
CLINICAL_EXAMPLE := ros_ws/src/incision_planner/incision_planner/core/data/clinical_example
SCENE_OUT ?= out/clinical_scene
SCENE_BUILD_ARGS ?= --tumour $(CLINICAL_EXAMPLE)/labels.nii.gz:3 --tumour-radius 0.01 \
    --forbidden liver=$(CLINICAL_EXAMPLE)/labels.nii.gz:1 --forbidden vessel=$(CLINICAL_EXAMPLE)/labels.nii.gz:4 \
    --organ $(CLINICAL_EXAMPLE)/labels.nii.gz:2 --registration $(CLINICAL_EXAMPLE)/registration.tfm \
    --registration-fixed lps-world \
    --path-markups $(CLINICAL_EXAMPLE)/path.mrk.json --candidates-markups $(CLINICAL_EXAMPLE)/ports.mrk.json
scene-build: setup
	$(RUN) $(call WITH_ARGS,$(SCENE_BUILD_ARGS)) python -m incision_planner.apps.scene_build build --out $(SCENE_OUT)

bench: setup
	@if [[ -f scripts/bench.py ]]; then \
	    $(RUN) python scripts/bench.py --out $(BENCH_OUT); \
	else \
	    echo "make bench: scripts/bench.py does not exist yet"; \
	fi

PLAN_ARGS ?=
CLIENT_ARGS ?=
# graph, scene and plan-client run in different terminals: they must share one domain (default 42), and
# NAMESPACE (default: the root namespace), e.g. `make graph NAMESPACE=/or2` and `make plan-client NAMESPACE=/or2`.
GRAPH_DOMAIN = ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-42}
NAMESPACE ?=
IN_NAMESPACE = $(if $(NAMESPACE),--ros-args -r __ns:=$(NAMESPACE))

plan: setup
	$(RUN) $(call WITH_ARGS,$(PLAN_ARGS)) python -m incision_planner.cli

graph: setup
	$(GRAPH_DOMAIN) $(RUN) python scripts/run_graph.py $(if $(NAMESPACE),--namespace $(NAMESPACE))

scene: setup
	$(GRAPH_DOMAIN) $(RUN) ros_ws/install/incision_planner/lib/incision_planner/replay bags/nephrectomy_scene \
	    --wait-scene 60 $(IN_NAMESPACE)

plan-client: setup
	$(GRAPH_DOMAIN) $(RUN) $(call WITH_ARGS,$(strip $(CLIENT_ARGS) $(IN_NAMESPACE))) ros_ws/install/incision_planner/lib/incision_planner/plan_client

clean:
	rm -rf ros_ws/build ros_ws/install ros_ws/log out .pytest_cache .ruff_cache
	find . -path ./.venv -prune -o -type d -name __pycache__ -prune -exec rm -rf {} +
	find ros_ws/src -type d -name '*.egg-info' -prune -exec rm -rf {} +

distclean: clean
	rm -rf .venv

FORCE:
