# cdm_ros: two commands on a fresh machine (Debian 12, Python 3.11, no ROS needed).
#   make demo    create .venv if missing, install everything pinned, run `cdm demo`
#   make test    same setup, then the test suite
# Other targets: venv, lint, clean, distclean. Variables: DURATION, PYTEST_ARGS, PYTHON.

SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := test

PYTHON ?= python3
VENV := .venv
VENV_PY := $(VENV)/bin/python
PIP := $(VENV_PY) -m pip
# Exactly this torch: `pip install torch==2.13.0` takes the CPU build that lies on the
# machines' disk; an unpinned torch would download a multi-GB CUDA build.
TORCH_SPEC := torch==2.13.0
EXTRAS := ros,train,dev,ray

# The install is redone whenever what it depends on changes.
INSTALL_INPUTS := setup.py setup.cfg constraints.txt
INSTALL_HASH := $(shell cat $(INSTALL_INPUTS) | sha256sum | cut -c1-16)
STAMP := $(VENV)/.installed-$(INSTALL_HASH)

DURATION ?= 30
PYTEST_ARGS ?= -q

# DDS stays on this machine unless the user chose otherwise (tests also pick their own
# ROS_DOMAIN_ID, see test/conftest.py).
ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_AUTOMATIC_DISCOVERY_RANGE
# The ros-* wheels re-exec Python once with LD_LIBRARY_PATH pointing into *their* venv
# and mark that with this variable; one inherited from another venv's Python would
# skip that step and leave the libraries of the wrong venv on the path.
unexport _ROS_WHEELS_BOOTSTRAP_COMPLETE

.PHONY: venv test demo lint clean distclean

venv: $(STAMP)

# The stamp's name carries the hash of INSTALL_INPUTS, so an edit to any of them
# (and only that) triggers a reinstall. torch goes first, on its own, from TORCH_SPEC.
# --no-build-isolation: cdm_ros is built with the venv's pinned setuptools, not with
# whatever setuptools an isolated build environment would fetch today.
$(STAMP):
	test -x $(VENV_PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -c constraints.txt --upgrade pip setuptools
	$(PIP) install -c constraints.txt '$(TORCH_SPEC)'
	$(PIP) install -c constraints.txt --no-build-isolation -e '.[$(EXTRAS)]'
	rm -f $(VENV)/.installed-*
	touch $@

# Exit status: 0 when pytest passes; otherwise make's own 2, with pytest's status
# printed. pytest's 5 ("no tests collected") counts as a failure, never a silent pass.
test: venv
	@status=0; $(VENV_PY) -m pytest $(PYTEST_ARGS) test || status=$$?; \
	if [ $$status -eq 5 ]; then \
	  echo "make test: pytest collected no tests (exit status 5)" >&2; \
	elif [ $$status -ne 0 ]; then \
	  echo "make test: pytest exited with status $$status" >&2; \
	fi; \
	exit $$status

demo: venv
	$(VENV)/bin/cdm demo --duration $(DURATION)

lint: venv
	$(VENV)/bin/ruff check cdm_ros test

clean:
	rm -rf build dist *.egg-info .pytest_cache .ruff_cache
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
