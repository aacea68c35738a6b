# Two commands on a fresh machine: `make demo` and `make test`.
# Each creates .venv and installs the package (with dev extras) when missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# XLA's CPU runtime writes every step's temporaries into freshly allocated memory, and on this
# kind of VM first-touch page faults bound the train steps (experiments.bench.train reports the
# fresh-buffer vs sustained bandwidth). Huge pages for malloc cut the faults: the small preset's
# steps run 1.25-1.45x faster (A/B on 2 cores). Harmless where unsupported.
export GLIBC_TUNABLES ?= glibc.malloc.hugetlb=1

.PHONY: demo test lint install

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m experiments.demo

test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(PY) -m ruff check . && $(PY) -m ruff format --check .
