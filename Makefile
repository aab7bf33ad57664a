# Two entry points (see README): `make demo` and `make test`. Both create the virtual
# environment on first use, from pyproject.toml only (everything: carbody[all,test]).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.carbody-installed
PIP := -m pip install --quiet --disable-pip-version-check
# The lower-bound and per-extra environments of `make test`, kept between runs (git-ignored):
# each is rebuilt only when pyproject.toml changes.
CI_VENVS := .ci-venvs
EXTRA_VENVS := core ni report replay
QUICK := -m "not slow" -p no:cacheprovider

.PHONY: demo test test-long quick soak lint lower-bounds extras oma-check hardware-tier bench install browser clean-venv

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python $(PIP) --upgrade pip
	$(BIN)/python $(PIP) -e '.[all,test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/carbody demo

# The README's test command: lint and the quick suite (about 10 minutes on 2 cores).
test: lint quick

# The long checks (about 30 minutes more on 2 cores; .ci/run runs both): the soak tests, seed
# studies and fuzz tests (marked slow), the quick suite again with every dependency at its
# declared lower bound, each extra in an environment of its own, the modal identification
# cross-checked against pyOMA2 (its own environment: it pulls in pandas, scikit-learn ...), and
# the NI hardware tier against the in-process fake (sim://) and the fake gRPC server.
test-long: soak lower-bounds extras oma-check hardware-tier

quick: $(STAMP) browser
	$(BIN)/python -m pytest -q $(QUICK)

# Soak tests (marked slow): deselected by the quick suite, run here explicitly.
soak: $(STAMP)
	$(BIN)/python -m pytest -q -m slow -p no:cacheprovider

# ruff (pyflakes, pycodestyle, bugbear) on everything, mypy on the three packages (pyproject.toml).
lint: $(STAMP)
	$(BIN)/ruff check --quiet .
	$(BIN)/mypy

# Every dependency (core and every extra) pinned at the lower bound pyproject.toml declares
# (.ci/lower_bounds.py), then the quick suite: the floors are versions that were tested.
$(CI_VENVS)/lower/.installed: pyproject.toml .ci/lower_bounds.py
	rm -rf $(CI_VENVS)/lower
	mkdir -p $(CI_VENVS)
	$(PYTHON) -m venv $(CI_VENVS)/lower
	$(PYTHON) .ci/lower_bounds.py > $(CI_VENVS)/lower-constraints.txt
	$(CI_VENVS)/lower/bin/python $(PIP) --upgrade pip
	$(CI_VENVS)/lower/bin/python $(PIP) -c $(CI_VENVS)/lower-constraints.txt -e '.[all,test]'
	touch $@

lower-bounds: $(CI_VENVS)/lower/.installed browser
	$(CI_VENVS)/lower/bin/python -m pytest -q $(QUICK)

# The core alone, and the core with one extra: tests/test_extras.py in each (what the extra
# adds works; without it, a one-line refusal that names the extra).
$(CI_VENVS)/%/.installed: pyproject.toml
	rm -rf $(CI_VENVS)/$*
	mkdir -p $(CI_VENVS)
	$(PYTHON) -m venv $(CI_VENVS)/$*
	$(CI_VENVS)/$*/bin/python $(PIP) --upgrade pip
	$(CI_VENVS)/$*/bin/python $(PIP) -e '.[pytest$(if $(filter-out core,$*),$(comma)$*)]'
	touch $@

comma := ,

extras: $(foreach e,$(EXTRA_VENVS),$(CI_VENVS)/$(e)/.installed)
	for e in $(EXTRA_VENVS); do \
	  echo "== carbody$$( [ $$e = core ] || echo "[$$e]" ) alone"; \
	  $(CI_VENVS)/$$e/bin/python -m pytest -q -p no:cacheprovider tests/test_extras.py || exit 1; \
	done

oma-check: $(CI_VENVS)/oma-check/.installed
	$(CI_VENVS)/oma-check/bin/python -m pytest -q -p no:cacheprovider tests/processing/analysis/test_modal_pyoma.py

# tests/logger/ni/test_hardware.py is opt-in (--daq): here against sim:// and the fake NI gRPC
# Device Server (carbody sim-daq), so the hardware tier cannot rot before a chassis is plugged in.
hardware-tier: $(STAMP)
	$(BIN)/python -m pytest -q -p no:cacheprovider tests/logger/ni/test_hardware.py --daq=sim://
	$(BIN)/python .ci/with_fake_daq.py $(BIN)/python -m pytest -q -p no:cacheprovider tests/logger/ni/test_hardware.py --daq={grpc}

# The report test opens the HTML report in headless Chromium (Debian's package).
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing chromium (Debian package) for the report test ..."; \
	    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } \
	      || echo "note: chromium could not be installed: the report's browser test will be skipped"; \
	  else echo "note: chromium is not installed and cannot be installed here: the report's browser test will be skipped"; fi; }

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean-venv:
	rm -rf $(VENV) $(CI_VENVS)
