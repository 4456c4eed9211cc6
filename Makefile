# videomocap: `make demo` (set up, then the main job on the bundled clip), `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= out
DEMO_ASF := videomocap/data/07.asf.gz
DEMO_AMC := videomocap/data/07_01.amc.gz

.PHONY: setup demo test lint bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml scripts/install_system.sh
	bash scripts/install_system.sh
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[all,train,dev]'
	touch $@

demo: setup
	$(BIN)/videomocap info $(DEMO_ASF) $(DEMO_AMC)
	$(BIN)/videomocap render --asf $(DEMO_ASF) --amc $(DEMO_AMC) -o $(OUT)/demo.mp4
	$(BIN)/videomocap render --asf $(DEMO_ASF) --amc $(DEMO_AMC) -o $(OUT)/demo.png
	$(BIN)/videomocap export --asf $(DEMO_ASF) --amc $(DEMO_AMC) -o $(OUT)/demo.bvh

test: setup
	$(BIN)/python -m pytest -q

lint: setup
	$(BIN)/ruff check videomocap scripts tests

bench: setup
	$(BIN)/python scripts/bench_kinematics.py

clean:
	rm -rf $(OUT) build .pytest_cache
