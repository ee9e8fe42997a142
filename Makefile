# Two commands on a fresh machine: `make demo` and `make test`.
# Both create .venv from the pinned requirements.lock, install the system packages
# that rendering needs when they are missing (checked on every call), then do their job.

PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
export VTK_DEFAULT_OPENGL_WINDOW ?= vtkOSOpenGLRenderWindow
export NUMBA_CACHE_DIR ?= $(CURDIR)/.numba_cache
export MPLBACKEND ?= Agg

.PHONY: demo test lint setup system-deps sample-data clean

setup: $(STAMP)

$(STAMP): requirements.lock pyproject.toml
	$(MAKE) system-deps
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(STAMP)

# libOSMesa gives VTK a window-less OpenGL context (vtkOSOpenGLRenderWindow);
# Debian's chromium renders and checks the HTML reports headless.
APT_INSTALL = apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq

system-deps:
	@if ! ldconfig -p | grep -q libOSMesa.so; then \
	  echo "installing libosmesa6 for off-screen rendering"; \
	  $(APT_INSTALL) libosmesa6 >/dev/null; \
	fi
	@if ! command -v chromium >/dev/null 2>&1; then \
	  echo "installing chromium for the HTML reports"; \
	  $(APT_INSTALL) chromium >/dev/null; \
	fi

# The main job: every patient of configs/patients.tsv (sample_data/) through every stage,
# to results/<patient>/report.html. `snakemake demo_scenes` runs the engine demo scenes.
demo: system-deps $(STAMP)
	PATH=$(CURDIR)/$(BIN):$$PATH $(BIN)/snakemake --profile workflow/profiles/local

# ruff (pinned in requirements.lock, configured in pyproject.toml) over every Python file;
# workflow/ holds only Snakemake rules, which ruff does not read.
lint: $(STAMP)
	$(BIN)/ruff check src tests bench

# Lint first, then two workers (the CI machine's two cores), each test module kept on one
# worker so that its fixtures are built once.
test: system-deps $(STAMP) lint
	$(BIN)/python -m pytest -q -n 2 --dist loadscope

# sample_data/ holds only what `heartsteer phantom` makes (see README.md).
sample-data: $(STAMP)
	rm -rf sample_data/phantom01 sample_data/phantom02
	$(BIN)/heartsteer phantom --out sample_data --id phantom01 --preset default --seed 1 --format nifti
	$(BIN)/heartsteer phantom --out sample_data --id phantom02 --preset variant --seed 2 --format dicom

clean:
	rm -rf results logs .snakemake .numba_cache
