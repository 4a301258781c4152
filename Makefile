# sphinx-lab — fresh-machine entry points:
#   make demo   the main job on a small default: `waypoint --budget demo`, SPHINX against Vanilla on
#               the Drawer (about 6 min on 2 cores; benchmarks/results/waypoint_demo/report.md)
#   make test   the test suite
# Both run `make setup` first, which is idempotent.

VENV      ?= .venv
PYTHON    ?= python3
PY        := $(VENV)/bin/python
# Pinned CPU torch, installed BEFORE the package so no multi-GB CUDA build is pulled in.
TORCH_SPEC ?= torch==2.13.0
PYTEST_ARGS ?=

.PHONY: setup system venv demo test test-fast lint format bench docs clean help lab notebooks-sync

help:
	@echo "make setup | demo | test | test-fast | lint | format | bench | docs | lab | notebooks-sync | clean"

setup: system venv

# System packages for CPU rendering (Mesa lavapipe from bookworm-backports when no GPU Vulkan).
system:
	@bash scripts/setup_system.sh

venv: $(VENV)/.stamp-setup

$(VENV)/.stamp-setup: setup.cfg pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install -q --upgrade pip wheel setuptools
	@$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q "$(TORCH_SPEC)"
	@$(PY) -m pip install -q -e ".[dev]"
	@$(PY) -c "import torch, sphinx_lab; print('[setup] torch', torch.__version__, '| sphinx-lab', sphinx_lab.__version__)"
	@touch $@

demo: setup
	$(PY) -m ablations.run waypoint --budget demo

test: setup
	$(PY) -m pytest -q $(PYTEST_ARGS)

# Unit tests only (no simulator).
test-fast: setup
	$(PY) -m pytest -q -m "not sim" $(PYTEST_ARGS)

# ruff: lint rules and formatting (pyproject.toml [tool.ruff]); `make format` fixes what it can.
lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: setup
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

bench: setup
	$(PY) benchmarks/bench_pointcloud.py

# JupyterLab on notebooks/ with the [notebooks] extra (JupyterLab + jupytext). The repository's
# .jupyter/jupyter_server_config.py turns jupytext on and makes .py files open as notebooks.
# No browser is started without a display (Linux) or under CI: open the printed URL instead.
LAB_ARGS ?=
LAB_NO_BROWSER := $(if $(CI),1,$(if $(filter Darwin,$(shell uname -s)),,$(if $(DISPLAY)$(WAYLAND_DISPLAY),,1)))
lab: setup $(VENV)/.stamp-notebooks
	@echo "[lab] JupyterLab on notebooks/; open the http://...?token=... URL it prints below (Ctrl-C twice to stop)"
	$(VENV)/bin/jupyter lab --config=.jupyter/jupyter_server_config.py \
		$(if $(LAB_NO_BROWSER),--no-browser) $(if $(filter 0,$(shell id -u)),--allow-root) $(LAB_ARGS)

$(VENV)/.stamp-notebooks: $(VENV)/.stamp-setup setup.cfg
	@$(PY) -m pip install -q -e ".[dev,notebooks]"
	@touch $@

# Re-write every notebooks/NN_name.ipynb from its NN_name.py (no outputs), then check the pairs.
# FORCE=1 also overwrites an .ipynb that was edited after its .py.
notebooks-sync: venv
	$(PY) scripts/check_notebooks.py --sync $(if $(FORCE),--force)

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
