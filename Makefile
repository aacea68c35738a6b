# Two commands on a fresh machine: `make demo` and `make test`.
# Each creates .venv and installs the locked environment (requirements.lock: every
# dependency at an exact version, with hashes) the first time, or when the lock changes.
# `make lock` refreshes the lock to what PyPI serves today (then run `make test`).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
LOCK := requirements.lock
# The lock is written by uv's resolver; pinned so that `make lock` is reproducible too.
UV_VERSION := 0.13.15
# XLA's CPU runtime writes every step's temporaries into freshly allocated memory, and on this
# kind of VM first-touch page faults bound the train steps (experiments.bench.train reports the
# fresh-buffer vs sustained bandwidth). Huge pages for malloc cut the faults: the small preset's
# steps run 1.25-1.45x faster (A/B on 2 cores). Harmless where unsupported.
export GLIBC_TUNABLES ?= glibc.malloc.hugetlb=1

.PHONY: demo test lint install lock

# --require-hashes: every file pip downloads must match the lock. --no-deps + --no-build-isolation
# for the project itself: its dependencies and its build backend (setuptools) come from the lock,
# not from whatever PyPI serves on the day.
$(STAMP): $(LOCK) pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --require-hashes --no-deps -r $(LOCK)
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	$(PY) -m pip check
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m experiments.demo

test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(PY) -m ruff check . && $(PY) -m ruff format --check .

# The dependencies of pyproject.toml (with the dev extra) and of its build system, resolved
# afresh for CPython 3.11 on Linux; uv runs from a throwaway environment so the lock does not
# depend on what .venv holds.
lock:
	rm -rf $(VENV)-uv && $(PYTHON) -m venv $(VENV)-uv
	$(VENV)-uv/bin/python -m pip install -q uv==$(UV_VERSION)
	$(PYTHON) -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['build-system']['requires']))" \
	  | $(VENV)-uv/bin/uv pip compile pyproject.toml - --extra dev --generate-hashes \
	      --python-version 3.11 --python-platform x86_64-manylinux_2_28 --no-header -o $(LOCK)
	rm -rf $(VENV)-uv
	@echo "$(LOCK) refreshed: review 'git diff $(LOCK)', then 'make test' and 'make demo'"
