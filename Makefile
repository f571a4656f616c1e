# bhq — every target installs what it needs into .venv first (Python ≥ 3.11 and pip only).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
BHQ    := $(VENV)/bin/bhq
PATH_  ?= parabola

.PHONY: install install-run bytecode generate check test test-slow lint format bench sim paper clean

# Two installs: the run time alone (what `make sim` and `make paper` need: sympy, numpy, scipy,
# typer, matplotlib) and the development one (`[dev]`: pytest, ruff, mujoco, numba, dask), which
# includes it. numba (`bhq[fast]`) is left out of the run time: `--backend auto` does not use it for
# a `bhq sim` run shorter than backend_min_t = 600 s (its import and cache load cost more than such a
# run; docs/performance.md), so it would not speed up the main job.
install: $(VENV)/.installed

install-run: $(VENV)/.installed-run

$(VENV)/.installed-run: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e .
	$(PY) -m compileall -q generated
	touch $@

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	$(PY) -m compileall -q generated
	touch $(VENV)/.installed-run $@

# Byte-code of the project's own packages, as pip writes it for installed ones (an editable
# install does not; where PYTHONDONTWRITEBYTECODE is set every process compiled them anew).
bytecode: install-run
	$(PY) -m compileall -q bhq engine cli bhq_codegen generated

generate: install        ## derive the equations and rewrite generated/
	$(BHQ) generate

check: install           ## regenerate in memory, diff against generated/, run the proofs
	$(BHQ) check

test: install            ## the proofs and every test but the slow ones (under 15 min on 2 cores)
	MPLBACKEND=Agg $(BHQ) check
	MPLBACKEND=Agg $(PY) -m pytest -q -m "not slow"

test-slow: install       ## the slow tests (over ~10 s each: derivations, processes, clusters)
	MPLBACKEND=Agg $(PY) -m pytest -q -m slow

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: install
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: install bytecode         ## speed figures, each beside a baseline measured in the same run
	MPLBACKEND=Agg $(PY) bench/run.py

sim: bytecode            ## the main job: path following on the parabola, with figures
	MPLBACKEND=Agg $(BHQ) sim --path $(PATH_)

paper: bytecode          ## the paper's simulated figures 5-10 and REPORT.md
	MPLBACKEND=Agg $(BHQ) paper

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
