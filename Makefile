# The two commands a newcomer types (README): `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out

.PHONY: demo test bench setup clean

# pip takes the CPU build torch==2.13.0 from this machine's disk; a plain `torch` could pull a
# multi-GB CUDA build. The project's own range admits it, so the second install adds nothing.
$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet "torch==2.13.0"
	$(BIN)/pip install --quiet -e ".[test,cluster]"
	touch $@

setup: $(BIN)/.installed

demo: setup
	$(BIN)/icoil demo --out $(OUT)

test: setup
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/python benchmarks/bench_keyspace.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
