# Two commands for a newcomer: `make demo` and `make test`.
VENV  ?= .venv
PY    := $(VENV)/bin/python
STAMP := $(VENV)/.localillum-installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml tools/bootstrap.sh
	VENV=$(VENV) bash tools/bootstrap.sh
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/localillum demo -o out

test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check localillum tests
	$(VENV)/bin/ruff format --check localillum tests

bench: $(STAMP)
	$(VENV)/bin/localillum bench --quick -o out/bench.json

clean:
	rm -rf out .pytest_cache
