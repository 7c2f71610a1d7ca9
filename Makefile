# Everything goes through the virtual environment; `.venv/.installed` is rebuilt when
# pyproject.toml changes, so `make test` on a fresh clone installs first.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
RECIPE ?= emfac_5v5
ARGS ?=
EXP ?= nash_verification

.PHONY: venv test lint bench train eval experiment clean

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# torch first and by exact version, so pip takes the local CPU wheel and no resolver
	# ever reaches for a CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev,ray]'
	touch $@

test: venv
	$(BIN)/python -m pytest

lint: venv
	$(BIN)/ruff check emfac envs tests benchmarks

bench: venv
	$(BIN)/python -m benchmarks.run $(ARGS)

train: venv
	$(BIN)/emfac train $(RECIPE) $(ARGS)

eval: venv
	$(BIN)/emfac eval $(RUN) $(ARGS)

experiment: venv
	$(BIN)/emfac experiment $(EXP) $(ARGS)

clean:
	rm -rf $(VENV) runs reports
