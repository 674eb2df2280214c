# The three README commands. Each creates or reuses .venv in the repo and installs
# the project into it with the extras it needs; nothing relies on a hand install.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
# torch==2.13.0 is pinned in pyproject (train extra): a looser pin pulls a CUDA build.
PIP    := $(PY) -m pip --disable-pip-version-check -q

.PHONY: demo test lint test-fast test-jetson bench clean venv

$(PY):
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 10), "Python >= 3.10 is required, found " + sys.version.split()[0]'
	$(PYTHON) -m venv $(VENV)

# One stamp per set of extras, remade when pyproject.toml changes.
$(VENV)/.stamp-%: pyproject.toml | $(PY)
	@echo "installing mmqn[$(subst +,$(comma),$*)] into $(VENV) (log: $(VENV)/pip-$*.log)"
	@$(PIP) install -e '.[$(subst +,$(comma),$*)]' > $(VENV)/pip-$*.log 2>&1 \
	  || { grep -v "is ignored: it is neither" $(VENV)/pip-$*.log; echo "pip install failed"; exit 1; }
	@$(PY) -c 'import controller, hil_sim' && touch $@

comma := ,
SIM_EXTRAS  := sim+ros
# cluster (ray) is for `mmqn sweep --backend ray` and its tests: make test has it, make demo does not.
FULL_EXTRAS := sim+ros+train+cluster+dev

venv: $(VENV)/.stamp-$(FULL_EXTRAS)

demo: $(VENV)/.stamp-$(SIM_EXTRAS)
	$(VENV)/bin/mmqn demo

# ruff (style and bugs), mypy (controller/ typed) and import-linter (the architecture's contracts
# in pyproject.toml): any finding fails. `make test` runs it first.
lint: $(VENV)/.stamp-$(FULL_EXTRAS)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports

# Two pytest-xdist workers: every test is written to pass with one core busy beside it (CI
# machines are shared), and on this 2-core machine the suite takes half the time. The tests that
# load every core themselves or run on the wall clock share one xdist group, so they never run
# beside each other. TEST_WORKERS=0 runs it in one process.
TEST_WORKERS ?= 2
XDIST = $(if $(filter 0,$(TEST_WORKERS)),-p no:xdist,-n $(TEST_WORKERS) --dist loadgroup)

# pytest exits 5 when it collected no test: that is a broken suite, not a pass.
test: lint
	@$(PY) -m pytest $(XDIST); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests; failing on purpose"; exit 1; fi; \
	exit $$rc
	@$(MAKE) --no-print-directory test-jetson

# Everything but the ros, hil and slow markers: about a minute.
test-fast: $(VENV)/.stamp-$(FULL_EXTRAS)
	@$(PY) -m pytest $(XDIST) -m "not ros and not hil and not slow"; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test-fast: pytest collected no tests; failing on purpose"; exit 1; fi; \
	exit $$rc

# The board's Python (docs/jetson.md): JetPack 6's Python 3.10 with numpy < 2 and onnxruntime 1.23, in
# a venv of its own holding only the controller's dependencies and the test tools. `pytest --jetson`
# (tests/conftest.py) runs every test that needs no pybullet, gymnasium, torch or rclpy.
PYTHON310 ?= $(or $(shell for p in python3.10 $${PYENV_ROOT:-$$HOME/.pyenv}/versions/3.10*/bin/python3.10; do \
               "$$p" -c 'import sys; assert sys.version_info[:2] == (3, 10)' 2>/dev/null && { echo "$$p"; break; }; done),python3.10)
JVENV := .venv-jetson
JPY   := $(JVENV)/bin/python
JETSON_PINS := numpy==1.26.4 onnx==1.23.2 onnxruntime==1.23.2 'threadpoolctl>=3.1' \
               'filterpy>=1.4.5' 'pytest>=8' 'pytest-timeout>=2.3' 'pytest-xdist>=3.5' 'hypothesis>=6.100' \
               'pyyaml>=6.0.3'

$(JPY):
	@$(PYTHON310) -c 'import sys; assert sys.version_info[:2] == (3, 10)' 2>/dev/null \
	  || { echo "make test-jetson: no Python 3.10 found; install python3.10 (and python3.10-venv) or set PYTHON310=/path/to/python3.10"; exit 1; }
	$(PYTHON310) -m venv $(JVENV)

$(JVENV)/.stamp: pyproject.toml Makefile | $(JPY)   # the pins live here: a change reinstalls
	@echo "installing mmqn (no extras) with $(JETSON_PINS) into $(JVENV) (log: $(JVENV)/pip.log)"
	@{ $(JPY) -m pip --disable-pip-version-check -q install --no-deps -e . \
	   && $(JPY) -m pip --disable-pip-version-check -q install $(JETSON_PINS); } > $(JVENV)/pip.log 2>&1 \
	  || { grep -v "is ignored: it is neither" $(JVENV)/pip.log; echo "pip install failed"; exit 1; }
	@$(JPY) -c 'import controller, numpy, onnxruntime; assert numpy.__version__.startswith("1.26.")' && touch $@

test-jetson: $(JVENV)/.stamp
	@$(JPY) -m pytest $(XDIST) --jetson -p no:cacheprovider; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test-jetson: pytest collected no tests; failing on purpose"; exit 1; fi; \
	exit $$rc

bench: $(VENV)/.stamp-$(FULL_EXTRAS)
	$(VENV)/bin/mmqn bench

clean:
	rm -rf $(VENV) $(JVENV) build *.egg-info .pytest_cache

# Do the controller's dependencies resolve as aarch64 wheels for JetPack 6's Python (3.10) and
# for Python 3.12 (Ubuntu 24.04)? onnxruntime's aarch64 wheels carry manylinux_2_27/2_28 tags,
# so all three platforms are named (docs/design.md §9). It downloads about 200 MB into a temporary
# directory, so it is not part of `make test`; docs/jetson.md records what it resolved.
JETSON_DEPS      := numpy onnx 'onnxruntime>=1.23' threadpoolctl filterpy
JETSON_PLATFORMS := --platform manylinux_2_28_aarch64 --platform manylinux_2_27_aarch64 --platform manylinux2014_aarch64
.PHONY: check-jetson
check-jetson: | $(PY)
	@tmp=$$(mktemp -d) && trap 'rm -rf "$$tmp"' EXIT && for py in 3.10 3.12; do \
	  $(PIP) download --only-binary=:all: $(JETSON_PLATFORMS) --python-version $$py --implementation cp \
	    --dest "$$tmp/$$py" $(JETSON_DEPS) > "$$tmp/pip-$$py.log" 2>&1 \
	    || { grep -v "is ignored: it is neither" "$$tmp/pip-$$py.log"; \
	         echo "check-jetson: the controller's dependencies do not resolve for aarch64 cp$$py"; exit 1; }; \
	  echo "aarch64 cp$$py: $$(ls "$$tmp/$$py" | grep -E '^(numpy|onnx|onnxruntime|threadpoolctl|filterpy)-' | cut -d- -f1,2 | tr '\n' ' ')"; \
	done
