# Two entry points for a fresh machine:
#   make run   - install into .venv and run the main job on the embedded default
#   make test  - install into .venv and run the test suite
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: install run test clean browser

# the exact releases in constraints.txt (pyproject.toml keeps ranges)
$(BIN)/.installed: pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q -c constraints.txt -e '.[all,test]'
	touch $@

install: $(BIN)/.installed

run: install
	$(BIN)/python -m sim_client.main_job

# the studio's browser test drives Debian's chromium (Playwright comes with the 'test' extra):
# installed here when it is absent and the machine allows it (root and apt-get)
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
	if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "make: installing chromium for the browser test (apt-get)"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null) \
	  || echo "make: chromium could not be installed: the browser test will say so"; \
	else echo "make: no chromium and no root apt-get: the browser test is skipped (it fails in CI)"; fi

test: install browser
	$(BIN)/python -m pytest -q tests

clean:
	rm -rf $(VENV) build *.egg-info
