# Two entry points for a fresh machine with Python 3.11: `make demo` and `make test`.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test bench clean

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found; install Python 3.11 or run make PYTHON=/path/to/python3.11"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip >/dev/null
	$(BIN)/pip install -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)
	@scripts/system-deps.sh
	@if [ -f server/dashboard/package.json ]; then cd server/dashboard && npm ci --no-audit --no-fund; fi

demo: setup
	$(BIN)/qtm-live demo

test: setup
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/qtm-live bench --quick

clean:
	rm -rf $(VENV)
