# Everything goes through the virtual environment; `.venv/.installed` is rebuilt when
# pyproject.toml changes, so `make test` on a fresh clone installs first.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
RECIPE ?= emfac_5v5
ARGS ?=
EXP ?= nash_verification

.PHONY: venv browser test lint bench train eval eval-needs-run experiment clean

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# torch first and by exact version, so pip takes the local CPU wheel and no resolver
	# ever reaches for a CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev,ray,deploy,envs,stats]'
	touch $@

# Debian's Chromium for the replay's browser test (tests/test_replay_html.py), installed only
# when missing; where it cannot be installed (no root, no apt) the browser tests are skipped.
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
	  { if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	      apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium \
	      || echo "chromium could not be installed: the browser tests will be skipped"; \
	    else echo "no chromium and no root apt-get: the browser tests will be skipped"; fi; }

# one worker per core; a file's tests stay on one worker (they share fixtures and folders)
test: venv browser
	$(BIN)/python -m pytest -n auto --dist loadfile

lint: venv
	$(BIN)/ruff check emfac envs tests benchmarks

bench: venv
	$(BIN)/python -m benchmarks.run $(ARGS)

train: venv
	$(BIN)/emfac train $(RECIPE) $(ARGS)

# the missing RUN is said before any installing
eval: eval-needs-run venv
	$(BIN)/emfac eval $(RUN) $(ARGS)

eval-needs-run:
	@test -n "$(RUN)" || { echo "make eval: give the run, RUN=runs/<recipe>/<run-id>" >&2; exit 2; }

experiment: venv
	$(BIN)/emfac experiment $(EXP) $(ARGS)

clean:
	rm -rf $(VENV) runs reports
