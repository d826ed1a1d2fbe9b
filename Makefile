# Two commands do all the set-up: `make demo` and `make test`.
# Both create .venv, install libusb (open3d needs it), Chromium (the browser review test;
# Debian's package, skipped with a message where it cannot be installed), pinned torch and the project.
PYTHON ?= python3
VENV ?= .venv
TORCH_SPEC ?= torch==2.13.0
# Test processes (pytest-xdist; each file's tests in one process, so module fixtures are
# built once). 2 fits this machine's two cores; PYTEST_WORKERS=0 runs in one process.
PYTEST_WORKERS ?= 2
PYTEST_PARALLEL := $(if $(filter 0,$(PYTEST_WORKERS)),,-n $(PYTEST_WORKERS) --dist loadfile)
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup demo test test-fast bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then \
	  echo "installing libusb-1.0-0 (open3d needs it)"; \
	  (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq libusb-1.0-0)); \
	fi
	@if ! command -v chromium >/dev/null 2>&1; then \
	  echo "installing chromium (the review tests drive it headless)"; \
	  (apt-get install -y -qq chromium >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq chromium) >/dev/null 2>&1) \
	    || echo "chromium could not be installed: tests/test_review_browser.py will skip"; \
	fi
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH_SPEC)"
	$(PY) -m pip install -q -e ".[test]"
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/afmap demo --out runs/demo

test: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_PARALLEL)

# The edit loop: every test but those marked slow (the shipped checkpoint's figures, the
# browser, Ray, training runs, fuzzing, whole-sequence pose sources).
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow" $(PYTEST_PARALLEL)

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) runs
