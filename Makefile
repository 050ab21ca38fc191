# The two commands of the README: `make demo` and `make test`. Both create .venv from nothing.
PY := .venv/bin/python
PYTEST_ARGS ?=

.PHONY: setup demo test test-fast bench validator data-synthetic clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) -m markerless demo

test: setup validator
	$(PY) -m pytest -n 2 --durations=15 $(PYTEST_ARGS)

test-fast: setup
	$(PY) -m pytest -n 2 -m "not slow" $(PYTEST_ARGS)

# The bundled synthetic take, regenerated from its scene spec (bit for bit on the same kind of CPU).
data-synthetic: setup
	$(PY) -m markerless synth --spec data-synthetic/scenes/demo.json -o data-synthetic/demo --overwrite

bench: setup
	$(PY) bench/run.py

# Khronos glTF-Validator for the glTF tests (npm, pinned in package.json / package-lock.json).
validator:
	@if command -v npm >/dev/null 2>&1 && [ -f package.json ]; then \
		[ -d node_modules/gltf-validator ] || npm ci --no-audit --no-fund --silent; \
	else echo "validator: npm not found; glTF validation tests will fail" >&2; fi

clean:
	rm -rf .venv .tools node_modules .pytest_cache
