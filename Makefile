# softsense: `make demo` runs the main job, `make test` the whole test suite.
# Both create the virtual environment on first use and reinstall when pyproject.toml changes.

VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
# The CPU build of PyTorch. Installed first so the plain `torch` requirement of the package
# does not pull a multi-GB CUDA build; override (e.g. TORCH_SPEC=torch) on a GPU machine.
TORCH_SPEC ?= torch==2.13.0
# Where `make demo` writes its experiment (runs, data, report). Not `demo-output`: that is the
# default folder of `softsense demo`, a different job (the crawler's GIF and summary).
DEMO_OUT ?= demo-experiment

.PHONY: demo test lint format bench clean

$(VENV)/.base: 
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH_SPEC)"
	touch $@

$(VENV)/.installed: pyproject.toml $(VENV)/.base
	$(PY) -m pip install -q -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml $(VENV)/.base
	$(PY) -m pip install -q -e ".[test]"
	touch $@

# The main job: elephant2d motion data (quick profile, generated once and reused), then the
# learned placement against random and QR at tau = 5 with 3 seeds, and the report.
demo: $(VENV)/.installed
	$(VENV)/bin/softsense experiment --robots elephant2d --budgets 5 \
		--methods learned random qr --seeds 3 --profile quick --out $(DEMO_OUT)

test: $(VENV)/.installed-test chromium
	$(VENV)/bin/ruff check src tests benchmarks examples
	$(VENV)/bin/ruff format --check src tests benchmarks examples
	$(PY) -m pytest

# Headless Chromium for the end-to-end browser test of `softsense pick` (tests/test_pick.py):
# Debian's package, installed when `chromium` is not on PATH (CI runs as root). Without it that
# test fails, so install it by hand where apt-get is not available.
.PHONY: chromium
chromium:
	@command -v chromium >/dev/null || \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium)

lint: $(VENV)/.installed-test
	$(VENV)/bin/ruff check src tests benchmarks examples

format: $(VENV)/.installed-test
	$(VENV)/bin/ruff format src tests benchmarks examples
	$(VENV)/bin/ruff check --fix src tests benchmarks examples

bench: $(VENV)/.installed-test
	$(VENV)/bin/softsense bench sim --json

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
