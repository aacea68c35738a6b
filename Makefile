# Two commands on a fresh machine: `make demo` and `make test`.
# Each creates .venv and installs the locked environment (requirements.lock: every
# dependency at an exact version, with hashes) the first time, or when the lock changes.
# `make lock` refreshes the lock to what PyPI serves today (then run `make test`).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
LOCK := requirements.lock
EXPORT_LOCK := requirements-export.lock
PARITY_LOCK := requirements-parity.lock
# Where the CPU build of torch is found (see requirements-parity.lock).
TORCH_WHEELS ?= /opt/wheels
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
# jax2onnx comes from its own hashed file, without its requirements (see requirements-export.lock
# for why); `pip check` then judges every other package strictly and only jax2onnx's own
# unmet pins are let through.
$(STAMP): $(LOCK) $(EXPORT_LOCK) $(PARITY_LOCK) pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --require-hashes --no-deps -r $(LOCK)
	$(PY) -m pip install -q --require-hashes --no-deps -r $(EXPORT_LOCK)
	$(PY) -m pip install -q --require-hashes --no-deps -r $(PARITY_LOCK)
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	$(PY) -m pip check > $(VENV)/pip-check.txt || true
	@if grep -v -e '^jax2onnx ' -e '^No broken requirements found' $(VENV)/pip-check.txt; then \
	  echo "pip check: broken requirements above"; exit 1; fi
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m experiments.demo

test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(PY) -m ruff check . && $(PY) -m ruff format --check .

# The dependencies of pyproject.toml (with the dev and export extras) and of its build system, resolved
# afresh for CPython 3.11 on Linux; uv runs from a throwaway environment so the lock does not
# depend on what .venv holds.
lock:
	rm -rf $(VENV)-uv && $(PYTHON) -m venv $(VENV)-uv
	$(VENV)-uv/bin/python -m pip install -q uv==$(UV_VERSION)
	$(PYTHON) -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['build-system']['requires']))" \
	  | $(VENV)-uv/bin/uv pip compile pyproject.toml - --extra dev --extra export --generate-hashes \
	      --python-version 3.11 --python-platform x86_64-manylinux_2_28 --no-header -o $(LOCK)
	printf 'torch==2.13.0+cpu\ntransformers>=4.40\n' | $(VENV)-uv/bin/uv pip compile - -c $(LOCK) \
	  --find-links $(TORCH_WHEELS) --generate-hashes --python-version 3.11 \
	  --python-platform x86_64-manylinux_2_28 --no-header -o $(PARITY_LOCK).body
	{ sed -n '/^#/!q;p' $(PARITY_LOCK); cat $(PARITY_LOCK).body; } > $(PARITY_LOCK).new
	mv $(PARITY_LOCK).new $(PARITY_LOCK) && rm $(PARITY_LOCK).body
	rm -rf $(VENV)-uv
	@echo "$(LOCK) and $(PARITY_LOCK) refreshed: review 'git diff $(LOCK)', then 'make test' and 'make demo'"
