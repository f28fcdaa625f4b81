# Developer entry points. `make setup` is idempotent: it rebuilds .venv/ only when
# requirements.txt changed since the last successful install.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.requirements-installed

.PHONY: setup test render extension bench bench-quick clean

setup: $(STAMP)

$(STAMP): requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --disable-pip-version-check -q -r requirements.txt
	cp requirements.txt $(STAMP)

test: setup
	$(VENV)/bin/python -m pytest -q tests

render: setup
	./vpl-render

clean:
	rm -rf out dist build
