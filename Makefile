# softsense: `make demo` runs the main job, `make test` the whole test suite.
# Both create the virtual environment on first use and install the exact versions pinned in
# constraints.txt (what the suite was tested with); they reinstall only when pyproject.toml or
# constraints.txt changes. `make lock` rewrites constraints.txt from a fresh unconstrained
# install: run it to move to newer versions, then `make clean test`, and commit the new file only
# when the suite passes.

VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
# The CPU build of PyTorch. Installed first so the plain `torch` requirement of the package
# does not pull a multi-GB CUDA build; override (e.g. TORCH_SPEC=torch) on a GPU machine.
TORCH_SPEC ?= torch==2.13.0
# Where `make demo` writes its experiment (runs, data, report). Not `demo-output`: that is the
# default folder of `softsense demo`, a different job (the crawler's GIF and summary).
DEMO_OUT ?= demo-experiment
# The pinned versions (name==version, one a line); every install below passes it with -c.
CONSTRAINTS := constraints.txt

.PHONY: demo test lint format bench lock clean

$(VENV)/.base:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c $(CONSTRAINTS) "$(TORCH_SPEC)"
	touch $@

$(VENV)/.installed: pyproject.toml $(CONSTRAINTS) $(VENV)/.base
	$(PY) -m pip install -q -c $(CONSTRAINTS) -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml $(CONSTRAINTS) $(VENV)/.base
	$(PY) -m pip install -q -c $(CONSTRAINTS) -e ".[test]"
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

# Regenerate constraints.txt: a temporary venv, PyTorch as above, then softsense[test] with no
# constraints (the newest releases pyproject.toml allows), frozen. torch is written without its
# local label (+cpu) so that TORCH_SPEC still chooses the build. The old file is kept until the
# install has succeeded. Then run `make clean test` and commit constraints.txt only if it passes.
lock:
	@set -e; tmp=$$(mktemp -d); trap 'rm -rf "$$tmp"' EXIT; \
	$(PYTHON) -m venv "$$tmp/venv"; \
	"$$tmp/venv/bin/python" -m pip install -q --upgrade pip; \
	"$$tmp/venv/bin/python" -m pip install -q "$(TORCH_SPEC)"; \
	"$$tmp/venv/bin/python" -m pip install -q -e ".[test]"; \
	where=$$("$$tmp/venv/bin/python" -c 'import platform as p; print("Python", p.python_version() + ",", p.system(), p.machine())'); \
	{ echo "# The exact versions that \`make\` installs (pip install -c constraints.txt) and that the"; \
	  echo "# test suite was tested with: softsense[test] and everything it pulls in, PyTorch included."; \
	  echo "# Written by \`make lock\` ($$where): pip freeze --exclude-editable of a fresh"; \
	  echo "# unconstrained install, torch without its local label (+cpu). To move to newer versions:"; \
	  echo "# \`make lock\`, then \`make clean test\`; commit this file only when the suite passes."; \
	  "$$tmp/venv/bin/python" -m pip freeze --exclude-editable | sed -E 's/^(torch==[^+]*)\+.*/\1/'; \
	} > "$$tmp/constraints.txt"; \
	mv "$$tmp/constraints.txt" $(CONSTRAINTS); \
	echo "wrote $(CONSTRAINTS); now run: make clean test"

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
