# videomocap: `make demo` (set up, then the main job on the bundled sample clip), `make test`.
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
	# The main job: capture on the bundled sample clip (rendered from CMU 07_01 by `videomocap synth`,
	# see videomocap/data/sample.md), using its bundled 2D keypoints until the keypoint model is
	# good enough (drop --keypoints-in to run models/keypoints.onnx instead).
	$(BIN)/videomocap capture videomocap/data/sample.mp4 --keypoints-in videomocap/data/sample.keypoints.json \
		-o $(OUT)/sample.amc --overlay $(OUT)/sample_overlay.mp4 --joints $(OUT)/sample.joints.json
	$(BIN)/videomocap info --fps 30 $(OUT)/sample.asf $(OUT)/sample.amc
	$(BIN)/videomocap render --fps 30 --amc $(OUT)/sample.amc -o $(OUT)/sample.png
	$(BIN)/videomocap export --fps 30 --amc $(OUT)/sample.amc -o $(OUT)/sample.bvh
	$(BIN)/videomocap render --asf $(DEMO_ASF) --amc $(DEMO_AMC) -o $(OUT)/cmu_07_01.mp4

test: setup
	$(BIN)/python -m pytest -q

lint: setup
	$(BIN)/ruff check videomocap scripts tests

bench: setup
	$(BIN)/python scripts/bench_kinematics.py

clean:
	rm -rf $(OUT) build .pytest_cache
