# The two set-up commands: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo live-demo test lint typecheck bench clean venv

# Every extra (corelnav/extras.py says which command needs which) and the dev tools;
# constraints.txt pins torch to the CPU wheel so pip never resolves another one.
$(STAMP): pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e '.[all,dev]'
	touch $(STAMP)

venv: $(STAMP)

## demo: install, then run a real two-robot mission in the simulator
demo: $(STAMP)
	$(BIN)/corelnav run missions/demo.json --out runs/demo.mcap
	$(BIN)/corelnav replay runs/demo.mcap --check

## live-demo: the simulated robot team on 127.0.0.1, and `corelnav live` against it over Zenoh
live-demo: $(STAMP)
	$(BIN)/python tools/live_demo.py --mission missions/robot-demo.json --out runs/live-demo.mcap

MCAP_CHECK := tools/mcap-check/node_modules/.installed
$(MCAP_CHECK): tools/mcap-check/package.json
	@if command -v npm >/dev/null 2>&1; then \
	  (cd tools/mcap-check && npm ci --silent --no-audit --no-fund) && touch $(MCAP_CHECK); \
	else echo "npm not found: the @mcap/core interop test will be skipped"; fi

FOXGLOVE_SCHEMAS := tools/foxglove-schemas/node_modules/.installed
$(FOXGLOVE_SCHEMAS): tools/foxglove-schemas/package.json tools/foxglove-schemas/package-lock.json
	@if command -v npm >/dev/null 2>&1; then \
	  (cd tools/foxglove-schemas && npm ci --silent --no-audit --no-fund) && touch $(FOXGLOVE_SCHEMAS); \
	else echo "npm not found: the Foxglove schema tests will be skipped"; fi

## test: lint, type-check and the whole test suite
test: $(STAMP) $(MCAP_CHECK) $(FOXGLOVE_SCHEMAS)
	$(BIN)/ruff check engine adapters corelnav tests benchmarks tools
	$(BIN)/mypy engine adapters corelnav benchmarks
	$(BIN)/python -m pytest -p no:cacheprovider -rs tests; rc=$$?; \
	  if [ $$rc -eq 5 ]; then echo "pytest collected no tests: failing" >&2; exit 1; fi; exit $$rc

lint: $(STAMP)
	$(BIN)/ruff check engine adapters corelnav tests benchmarks tools

typecheck: $(STAMP)
	$(BIN)/mypy engine adapters corelnav benchmarks

## bench: every benchmark; each prints its figures as JSON last
bench: $(STAMP)
	@for b in benchmarks/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) runs *.egg-info .pytest_cache .mypy_cache .ruff_cache
