# Quick start: `make demo` and `make test` each create .venv when it is missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean-venv tacto docs

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade --quiet pip
	# The CPU build first: the project's own `torch>=...` range then installs nothing more.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# Two pytest workers of one torch thread each, one per core (pytest-xdist): the suite took
# 6 min 14 s this way against 9 min 5 s in one process on a 2-core machine.
test: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -n 2

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

demo: $(STAMP)
	$(PY) -m recipes.airl.train --config-name demo

# The documentation site (Sphinx, docs/conf.py) into build/docs: every warning is an error,
# every cross-reference must resolve. The `docs` extra installs into the same .venv.
DOCS_STAMP := $(VENV)/.installed-docs
$(DOCS_STAMP): $(STAMP)
	$(PY) -m pip install --quiet -e '.[dev,docs]'
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	$(PY) -m sphinx -b html -W --keep-going -q docs build/docs
	@echo "open build/docs/index.html"

bench: $(STAMP)
	$(PY) benchmarks/tactile.py

# Optional TACTO tactile backend (docs/envs.md, "TACTO backend"): OSMesa for headless OpenGL,
# the `tacto` extra, then tacto, urdfpy and pyrender without their unresolvable pins. `make test`
# does not need it. `make tacto VENV=.venv-tacto` installs into a separate environment.
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
tacto: $(STAMP)
	ldconfig -p | grep -q libOSMesa.so || ($(SUDO) apt-get update && $(SUDO) apt-get install -y libosmesa6)
	$(PY) -m pip install --quiet -e '.[dev,tacto]'
	$(PY) -m pip install --quiet --no-deps tacto==0.0.3 urdfpy==0.0.22 pyrender==0.1.45
	$(PY) -c "from tactile_airl_envs.tactile_sensor import TactoSensor as T; T((64, 64), {'o': ('sphere', 0.03)}).close(); print('TACTO backend OK')"

clean-venv:
	rm -rf $(VENV)
