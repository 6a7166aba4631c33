# Quick start: `make demo` runs the main job, `make test` runs the tests. Both set up .venv.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup demo test lint bench image clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/install.sh
	test -x $(PY) || python3 -m venv $(VENV)
	VENV=$(VENV) EXTRAS=test,ray sh scripts/install.sh
	touch $(STAMP)

demo: $(STAMP)
	$(PY) scripts/demo.py

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(PY) bench/run_all.py

# The runtime image with Debian's buildah from a debootstrap base (no Docker engine needed).
image:
	sh scripts/build_image.sh

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
