# cm4rasse — the two entry points are `make run` and `make test`; both set everything up.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SUDO   := $(shell [ "$$(id -u)" = "0" ] || echo sudo)
# Offscreen rendering on the CPU (Mesa llvmpipe through EGL); no display needed.
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

SYSTEM_PACKAGES := libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libglx-mesa0 chromium

.PHONY: run test test-fast lint format system-deps clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

system-deps:
	@missing=""; for p in $(SYSTEM_PACKAGES); do \
	  dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing:$$missing"; \
	  $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq --no-install-recommends $$missing; \
	fi

run: system-deps $(STAMP)
	$(VENV)/bin/cm4rasse serve

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/basedpyright

format: $(STAMP)
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

# Two workers (one per core), each test file on one of them (module fixtures built once).
test: system-deps $(STAMP) lint
	$(PY) -m pytest -q -n 2 --dist loadfile

# The unmarked tests (no simulator run to an outcome, no browser): seconds, for the edit loop.
test-fast: $(STAMP)
	$(PY) -m pytest -q -n 2 -m "not slow"

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
