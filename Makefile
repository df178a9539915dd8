# Two commands matter: `make run` and `make test`. Everything else is a step they call.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: run serve test bench migrate install chromium alfworld-ref clean

$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c requirements.lock -e '.[dev]'
	touch $@

install: $(STAMP)

migrate: install
	$(BIN)/alembic upgrade head

run: migrate
	$(BIN)/askloop serve

# Debian's Chromium, for the Playwright browser tests (no browser download).
chromium:
	@command -v chromium >/dev/null || (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null)

# The real alfworld==0.4.2 engine, in its own cached environment, for the conformance tests.
alfworld-ref:
	bash tests/alfworld_ref/setup.sh

test: install chromium alfworld-ref
	$(BIN)/pytest -q

bench: install alfworld-ref
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) askloop.db askloop.db-wal askloop.db-shm
