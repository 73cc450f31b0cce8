# Two commands do everything on a fresh machine:  make demo   and   make test
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out/demo

.PHONY: setup demo test lint clean
setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml scripts/setup.sh
	VENV=$(VENV) ./scripts/setup.sh

demo: setup
	$(VENV)/bin/avh demo --out $(OUT)

test: setup
	$(PY) -m ruff check src tests
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) out
