# gridnav-harness: every target creates the virtual environment it needs.
VENV    ?= .venv
PY      := $(VENV)/bin/python
HARNESS := $(VENV)/bin/harness
STAMP   := $(VENV)/.installed
# The CPU wheel of torch lies on disk; a bare 'torch' requirement would pull a CUDA build of several GB.
TORCH   ?= torch==2.13.0

.PHONY: install test lint smoke sweep-m1 sweep-m2 compare-m1 compare-m2 report tensorboard bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "$(TORCH)"
	$(PY) -m pip install --quiet -e '.[test,bench]'
	touch $@

test: install
	$(PY) -m ruff check .
	$(PY) -m pytest -q

lint: install
	$(PY) -m ruff check .

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
