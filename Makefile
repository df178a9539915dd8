# Two commands matter: `make run` and `make test`. Everything else is a step they call.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: run serve test test-llm-server lint lint-js typecheck docs bench migrate install chromium alfworld-ref clean

# This machine kind sets PYTHONDONTWRITEBYTECODE, so nothing a process compiles on import is kept: every process
# compiled all it imported again (the server took 3.4 s to import instead of 2.1, a process importing torch 11.7 s
# instead of 5.2). The commands here keep it: what is imported is compiled once, by whichever process imports it first.
unexport PYTHONDONTWRITEBYTECODE

$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet --no-compile -c requirements.lock -e '.[dev]'
	touch $@

install: $(STAMP)

migrate: install
	$(BIN)/alembic upgrade head

# askloop serve migrates the database itself, once it knows it can listen (a port in use stops it before that).
run: install
	$(BIN)/askloop serve

# Debian's Chromium, for the Playwright browser tests (no browser download).
chromium:
	@command -v chromium >/dev/null || (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null)

# The real alfworld==0.4.2 engine, in its own cached environment, for the conformance tests.
alfworld-ref:
	bash tests/alfworld_ref/setup.sh

# mypy and import-linter read the installed import names (askloop.backend, ...) from a tree of symlinks to
# the folders, since neither can follow setuptools' editable finder.
TYPECHECK := .cache/typecheck
typecheck: install
	mkdir -p $(TYPECHECK)/askloop
	for package in backend sim agents; do ln -sfn ../../../$$package $(TYPECHECK)/askloop/$$package; done
	cd $(TYPECHECK) && ../../$(BIN)/mypy --config-file ../../pyproject.toml --python-executable ../../$(BIN)/python \
		-p askloop.backend -p askloop.sim -p askloop.agents

# ESLint on the pages' scripts and axe-core for the accessibility tests, as package-lock.json pins them from the npm
# registry (npm ci again when the lock changes).
NODE_STAMP := node_modules/.installed-stamp
$(NODE_STAMP): package.json package-lock.json
	npm ci --no-audit --no-fund --loglevel=error
	touch $@

lint-js: $(NODE_STAMP)
	node_modules/.bin/eslint

lint: install typecheck lint-js
	cd $(TYPECHECK) && ../../$(BIN)/lint-imports --no-logo ../../pyproject.toml
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# The manual in docs/, built into .cache/site/ (mkdocs.yml); --strict makes a broken link fail the build.
# NO_MKDOCS_2_WARNING quiets the theme's notice of its end of life (May 2027), printed on every build.
docs: install
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

# Three workers on two cores: the suite waits on browsers, servers and sockets about half its time (user CPU 1.1 cores
# over a two-worker run). The alfworld reference is built by its tests' fixture (the same setup.sh), while the other
# workers test: built before them, its three minutes under CI's load were the set-up's longest step.
test: install chromium lint docs $(NODE_STAMP)
	$(BIN)/pytest -q -n 3 --dist loadfile --durations=25

# Opt-in: the LLM tests against llama.cpp's own server, built from source into ~/.cache/askloop-llama (about 20
# minutes of two cores the first time, about 2 after) with a tiny Llama made locally (tests/llm_server/setup.sh).
test-llm-server: install
	@set -e; built=$$(bash tests/llm_server/setup.sh); \
	ASKLOOP_LLAMA_PYTHON=$$(echo "$$built" | sed -n 1p) ASKLOOP_LLAMA_MODEL=$$(echo "$$built" | sed -n 2p) \
		$(BIN)/pytest -q -s -p no:xdist -m llm_server tests/test_llm_server.py

# The fast loop: lint, types, and the tests that need no browser, PostgreSQL, real ALFWorld engine, install or torch, and
# are not slow (-m replaces pyproject's addopts selection, so live_llm and llm_server are left out here again).
CHECK_TESTS := not browser and not postgres and not alfworld and not install and not train and not slow and not live_llm and not llm_server
.PHONY: check
check: lint
	$(BIN)/pytest -q -n 2 --dist loadfile -m '$(CHECK_TESTS)'

bench: install alfworld-ref
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) node_modules askloop.db askloop.db-wal askloop.db-shm
