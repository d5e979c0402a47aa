# Two entry points for a fresh machine:
#   make run   - install into .venv and run the main job on the embedded default
#   make test  - install into .venv and run the test suite
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: install run test clean

# the exact releases in constraints.txt (pyproject.toml keeps ranges)
$(BIN)/.installed: pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q -c constraints.txt -e '.[all,test]'
	touch $@

install: $(BIN)/.installed

run: install
	$(BIN)/python -m sim_client.main_job

test: install
	$(BIN)/python -m pytest -q tests

clean:
	rm -rf $(VENV) build *.egg-info
