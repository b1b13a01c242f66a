# The two commands of the README: `make demo` (the main job) and `make test` (the whole suite).
# Each makes what it needs: the project-local Python environment (.venv, from PyPI) and the
# release build. No environment variable is needed; the binaries find .venv's ONNX Runtime.

VENV   := .venv
PYTHON ?= python3
WORLD  ?= open
SEED   ?= 1

.PHONY: demo test venv build clean bench

venv: $(VENV)/.stamp

$(VENV)/.stamp: requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check -r requirements.txt
	touch $@

# The Python package uav_policy (pyenv/: PyO3, built by maturin from requirements.txt, offline:
# no build isolation), installed into .venv and rebuilt when the Rust or Python sources it is
# built from change (issue 20).
PYENV_SOURCES := $(shell find pyenv/src pyenv/python training/src autopilot/src sitl/src \
	mission/src policy-wire/src -name '*.rs' -o -name '*.py' -o -name '*.pyi' 2>/dev/null) \
	pyenv/Cargo.toml pyenv/pyproject.toml Cargo.lock training/configs/hover.toml \
	training/configs/paper.toml

venv: $(VENV)/.uav_policy.stamp

# scripts/pyenv_bench.py (in make bench) imports it.
bench: $(VENV)/.uav_policy.stamp

$(VENV)/.uav_policy.stamp: $(VENV)/.stamp $(PYENV_SOURCES)
	PATH="$(abspath $(VENV))/bin:$$PATH" $(VENV)/bin/pip install --quiet --disable-pip-version-check \
		--no-build-isolation --no-deps --force-reinstall ./pyenv
	touch $@

build:
	cargo build --release --workspace --bins

demo: venv build
	bash scripts/demo.sh $(WORLD) $(SEED)

# Tests run in the release profile: the integration tests start the release binaries, and the
# physics and training tests are much faster optimised.
test: venv build
	cargo test --release --workspace --doc --quiet
	@if cargo nextest --version >/dev/null 2>&1; then \
		cargo nextest run --release --workspace --no-fail-fast; \
	else \
		cargo test --release --workspace --no-fail-fast; \
	fi

# The benchmark's references (requirements-bench.txt: L2F) go into the same .venv, for the bench only.
$(VENV)/.bench-stamp: requirements-bench.txt $(VENV)/.stamp
	$(VENV)/bin/pip install --quiet --disable-pip-version-check -r requirements-bench.txt
	touch $@

bench: build $(VENV)/.bench-stamp
	bash scripts/bench.sh

clean:
	cargo clean
	rm -rf $(VENV)

# The viewer (issue 21): three.js from the npm registry into viewer/node_modules, pinned by
# viewer/package-lock.json (the viewer binary serves it; nothing is fetched at run time), and
# Debian's chromium for the viewer's headless-browser tests (installed when missing, as root).
.PHONY: web chromium clean-web

web: viewer/node_modules/.stamp

viewer/node_modules/.stamp: viewer/package.json viewer/package-lock.json
	cd viewer && npm ci --ignore-scripts --no-audit --no-fund
	touch $@

chromium:
	@command -v chromium >/dev/null 2>&1 || { \
		if [ "$$(id -u)" = 0 ]; then \
			apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
		else \
			echo "make: the viewer's tests need Debian's chromium: run 'sudo apt-get install -y chromium'" >&2; \
			exit 1; \
		fi; }

test: web chromium

clean: clean-web

clean-web:
	rm -rf viewer/node_modules
