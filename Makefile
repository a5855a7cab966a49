# Two commands do everything on a fresh clone:
#   make demo   creates .venv if missing, installs, runs the baseline evaluation, writes figures and tables
#   make test   creates .venv if missing, installs, runs lint and the test suite
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch first, from the pinned CPU wheel, so nothing pulls a CUDA build
	$(BIN)/python -m pip install --quiet -c constraints.txt torch==2.13.0
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	# every task, PBC + classical laws, paper scenarios + 20 seeded random starts, 60 s (table + figures)
	MPLBACKEND=Agg $(BIN)/pbc-eval --out results/eval
	# the paper's PBC over 300 s at dt = 0.01 s: how slow the time-periodic stabilizer is
	MPLBACKEND=Agg $(BIN)/pbc-eval --task stabilize --task track --policy pbc --episodes 1 --dt 0.01 \
		--seconds 300 --out results/pbc-300s

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	# static types of the public API (envs and control laws), as SB3 does
	$(BIN)/mypy pbc_envs baselines
	MPLBACKEND=Agg SDL_VIDEODRIVER=dummy $(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/run_benchmarks.py

clean:
	rm -rf $(VENV) results
