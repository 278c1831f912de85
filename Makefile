PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: venv demo test docs clean

# The package and what it needs at run time: all `make demo` installs.  uv (from PyPI, into the
# venv) installs the same versions as pip in a third of the time: 8.7 s against 27 s on a fresh
# 2-core machine with empty caches (2026-12-18), of which pip spent 11 s writing bytecode for
# 735 MB of packages (the demo's imports compile what they use, 2.3 s).  Without uv, pip.
$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q uv && $(BIN)/uv pip install --python $(BIN)/python -e . \
		|| $(BIN)/pip install -e .

# The test (and docs) extras, installed once more when pyproject.toml changes; then bytecode for
# everything (7.5 s), since the tests start many Python processes.
$(VENV)/.test-extras: $(BIN)/python pyproject.toml
	$(BIN)/uv pip install --python $(BIN)/python -e ".[test]" || $(BIN)/pip install -e ".[test]"
	$(BIN)/python -m compileall -q -j 0 $(VENV)/lib >/dev/null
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
