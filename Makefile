PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: venv demo test docs clean

# The package and what it needs at run time: all `make demo` installs.
$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip >/dev/null
	$(BIN)/pip install -e .

# The test (and docs) extras, installed once more when pyproject.toml changes.
$(VENV)/.test-extras: $(BIN)/python pyproject.toml
	$(BIN)/pip install -e ".[test]"
	touch $@

venv: $(VENV)/.test-extras

demo: $(BIN)/python
	$(BIN)/python -m ped_jax demo

test: $(VENV)/.test-extras
	$(BIN)/python -m pytest -q -n auto

# The documentation site (mkdocs.yml, docs/) into site/, strict: a warning or a broken
# reference fails.  A .venv made before the docs extra existed gets it first.
docs: $(BIN)/python
	$(BIN)/python -c "import mkdocs, material, mkdocstrings_handlers.python" 2>/dev/null || $(BIN)/pip install -e ".[docs]"
	NO_MKDOCS_2_WARNING=1 $(BIN)/python -m mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) ped_jax_demo site
