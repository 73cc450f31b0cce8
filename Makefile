# Two commands do everything on a fresh machine:  make demo   and   make test
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out/demo

.PHONY: setup demo test lint clean
setup: $(VENV)/.installed viewer/node_modules/.package-lock.json

$(VENV)/.installed: pyproject.toml scripts/setup.sh scripts/constraints.txt
	VENV=$(VENV) ./scripts/setup.sh

# the browser viewer's node modules, again when the lock file changes
viewer/node_modules/.package-lock.json: viewer/package-lock.json
	./scripts/setup.sh --viewer

demo: setup
	$(VENV)/bin/avh demo --out $(OUT)

test: setup lint
	./scripts/setup.sh --chromium
	$(PY) -m pytest -q

# the habits CI enforces: lint, formatting, types (also .pre-commit-config.yaml)
lint: setup
	$(PY) -m ruff check src tests benchmarks
	$(PY) -m ruff format --check src tests benchmarks
	$(PY) -m mypy

clean:
	rm -rf $(VENV) out viewer/node_modules
