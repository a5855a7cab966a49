# Two commands do everything on a fresh clone:
#   make demo   creates .venv if missing, installs, evaluates the PBCs, classical laws and pretrained agents, writes figures and tables
#   make test   creates .venv if missing, installs, checks the plain install, runs lint, types and the test suite
# and, while editing, the test suite less its slow tests on both cores, in under two minutes:
#   make test-fast
# and one more rewrites every generated table (the README's headline, the docs' results pages) from its command:
#   make results
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PLAIN := .venv-plain
PIP_OPTIONS := install --progress-bar on -c constraints.txt
PIP := python -m pip $(PIP_OPTIONS)

.PHONY: demo test test-suite test-fast results plain-install types lint bench docs clean

# pytest on both cores (pytest-xdist); loadgroup keeps each xdist_group on one worker (tests/conftest.py)
# PYTEST_ARGS: more pytest options, e.g. make test PYTEST_ARGS=--durations=20 (the slowest tests, docs/developer.md)
PYTEST_ARGS ?=
PYTEST := MPLBACKEND=Agg SDL_VIDEODRIVER=dummy $(BIN)/python -m pytest -q -n 2 --dist loadgroup $(PYTEST_ARGS)
# make test-fast: neither the slow tests (RL training, long simulations) nor the long ones (experiment scripts, solve_ivp certificates,
# shipped agents' table entries), nor the long fuzz profile (a -m given here replaces pyproject's)
FAST := -m "not slow and not long and not fuzz_long"

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --progress-bar on --upgrade pip
	# torch first, from the pinned CPU wheel, so nothing pulls a CUDA build
	$(BIN)/$(PIP) torch==2.13.0
	$(BIN)/$(PIP) -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	# pbc-eval --out results/eval (every task, PBC presets + classical laws, paper scenario + 20 seeded starts, 60 s),
	# then the PBCs, the classical laws and the pretrained flagship residual and pure agent on nominal and combined
	# (python -m pbc_eval.demo: results/demo/summary.md and each run's figures); tables printed
	MPLBACKEND=Agg $(BIN)/python -m pbc_eval.readme --run --only eval --into results
	MPLBACKEND=Agg $(BIN)/python -m pbc_eval.demo --out results/demo

results: $(STAMP)
	# every generated block: run its command (pbc_eval/readme.py lists them), paste its table into its page; this
	# re-tests the shipped agents and retrains the formation followers' residual (about an hour on 2 cores)
	MPLBACKEND=Agg $(BIN)/python -m pbc_eval.readme --run --write

plain-install: $(STAMP)
	# the release artifacts: sdist and wheel built (python -m build, no network: the venv's setuptools), their
	# metadata checked (twine check); the wheel installed into a fresh venv, which runs, from a folder outside the
	# repository, the README's Quickstart, pbc-eval's default policies (tuned presets included), gains="tuned" for
	# all three PBCs and --version; pbc-train names the extra it needs
	rm -rf $(PLAIN)
	$(BIN)/python -m build --no-isolation --sdist --wheel --outdir $(PLAIN)/dist .
	$(BIN)/twine check --strict $(PLAIN)/dist/*
	# the fresh venv without a pip of its own (the dev venv's pip installs into it) and without byte-compiling every
	# dependency at install time (Python compiles what the checks import): the two steps took 52 s, now 18 s
	$(PYTHON) -m venv --without-pip $(PLAIN)
	$(BIN)/python -m pip --python $(PLAIN)/bin/python $(PIP_OPTIONS) --no-compile $(PLAIN)/dist/*.whl
	mkdir -p $(PLAIN)/outside
	cd $(PLAIN)/outside && MPLBACKEND=Agg ../bin/python $(CURDIR)/tests/readme_snippets.py Quickstart
	cd $(PLAIN)/outside && MPLBACKEND=Agg ../bin/pbc-eval --episodes 1 --seconds 5 --no-figures --no-progress --out eval
	cd $(PLAIN)/outside && ../bin/python $(CURDIR)/tests/installed_package.py
	! $(PLAIN)/bin/pbc-train 2> $(PLAIN)/pbc-train.err
	grep -q "pip install 'pbc-envs\[train\]'" $(PLAIN)/pbc-train.err
	rm -rf $(PLAIN)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	# the release check, the types, the docs and the test suite side by side (make -j4; each output printed whole when
	# its part ends, pytest's last): the three checks are single-threaded and, run before pytest, left a core idle
	$(MAKE) -j4 --output-sync=target plain-install types docs test-suite

test-suite: $(STAMP)
	# the whole pytest suite on both cores (what make test runs beside its checks)
	$(PYTEST)

test-fast: $(STAMP)
	# the edit loop (under two minutes on 2 cores): what make test runs but the plain-install check, mypy, the docs and
	# the slowest tests (FAST above); make test before a commit
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(PYTEST) $(FAST)

types: $(STAMP)
	# static types of the public API (envs and control laws), as SB3 does
	$(BIN)/mypy pbc_envs baselines

docs: $(STAMP)
	# the documentation site (Sphinx, warnings are errors): docs/_build/html/index.html
	MPLBACKEND=Agg SDL_VIDEODRIVER=dummy $(BIN)/python -m sphinx -b html -W --keep-going -q docs docs/_build/html

bench: $(STAMP)
	$(BIN)/python benchmarks/run_benchmarks.py

clean:
	rm -rf $(VENV) $(PLAIN) results docs/_build docs/_generated
