PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: venv demo test clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip >/dev/null
	$(BIN)/pip install -e ".[test]"

venv: $(BIN)/python

demo: $(BIN)/python
	$(BIN)/python -m ped_jax demo

test: $(BIN)/python
	$(BIN)/python -m pytest -q -n auto

clean:
	rm -rf $(VENV) ped_jax_demo
