# Entry points: `make test` and `make demo` work on a fresh machine (they create .venv).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# The demo needs the runtime dependencies only; the tests need the dev extras too.
STAMP := $(VENV)/.installed-dev
STAMP_RUNTIME := $(VENV)/.installed-runtime
SOURCES := $(shell find crates python -name '*.rs' -o -name '*.py' -o -name '*.pyi' -o -name 'Cargo.toml') Cargo.toml pyproject.toml

.PHONY: install test test-rust test-python bench lint format demo clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# Editable install: maturin builds dexman._core (release) into python/dexman.
# lerobot-dataset imports torchvision (for image transforms) without declaring it, and every
# torchvision release pins one torch minor: installed without its dependencies, so that pip
# keeps the torch the project resolved instead of downloading another. Its transforms are
# pure Python and work on the newer torch. LeRobot decodes video features with torchcodec,
# which loads FFmpeg's shared libraries from the system: installed from Debian when missing
# (as root); without them the tests that decode through LeRobot say so and skip. Chromium
# (Debian's, headless) takes the screenshot of rerun's web viewer in tests/test_view.py.
TORCHVISION ?= torchvision==0.29.2
TORCHCODEC ?= torchcodec==0.17.0
# torchcodec imports without FFmpeg and loads its libraries at the first decode; this loads them.
export TORCHCODEC_PROBE := from torchcodec._internally_replaced_utils import load_core_libraries; load_core_libraries()
FFMPEG_LIBS ?= libavcodec59 libavformat59 libavutil57 libswscale6 libswresample4 libavdevice59 libavfilter8
$(STAMP): $(PY) $(SOURCES)
	$(PY) -m pip install --quiet -e '.[dev]'
	$(PY) -m pip install --quiet --no-deps '$(TORCHVISION)' '$(TORCHCODEC)'
	@$(PY) -c "$$TORCHCODEC_PROBE" 2>/dev/null || { \
		if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
			(DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(FFMPEG_LIBS) >/dev/null 2>&1 || \
			 { apt-get update -qq >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(FFMPEG_LIBS) >/dev/null 2>&1; }) || \
			echo "note: FFmpeg's libraries could not be installed; LeRobot video decoding is skipped"; \
		else echo "note: no FFmpeg libraries for torchcodec; LeRobot video decoding is skipped"; fi; }
	@command -v chromium >/dev/null || { \
		if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
			(DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null 2>&1 || \
			 { apt-get update -qq >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null 2>&1; }) || \
			echo "note: chromium could not be installed; the web viewer's screenshot test is skipped"; \
		else echo "note: no chromium; the web viewer's screenshot test is skipped"; fi; }
	@touch $(STAMP) $(STAMP_RUNTIME)

$(STAMP_RUNTIME): $(PY) $(SOURCES)
	$(PY) -m pip install --quiet -e .
	@touch $(STAMP_RUNTIME)

install: $(STAMP)

test: test-rust test-python

test-rust:
	cargo test --workspace --exclude dexman-py

test-python: $(STAMP)
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) benchmarks/geom.py --quick
	$(PY) benchmarks/kinematics.py --quick

lint: $(STAMP)
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check python tests benchmarks tools
	$(VENV)/bin/ruff format --check python tests benchmarks tools

format: $(STAMP)
	cargo fmt --all
	$(VENV)/bin/ruff format python tests benchmarks tools

# The whole pipeline on the bundled sample demos; `make demo DEMO_OUT=dir` picks the folder.
DEMO_OUT ?= demo_dataset
demo: $(STAMP_RUNTIME)
	$(VENV)/bin/dexman curate --videos datasets/samples --out $(DEMO_OUT) --preset demo
	@echo ""
	@echo "The skill dataset is in $(DEMO_OUT)/ (LeRobot v3.0; report.json has the per-demo summary)."
	@echo "Render an episode beside its demo: $(VENV)/bin/dexman render $(DEMO_OUT) --episode 0 --out skill.mp4"
	@echo "Load it in Python ($(VENV)/bin/python):"
	@echo "    from dexman import datasets"
	@echo "    ds = datasets.load('$(DEMO_OUT)'); print(ds.info['total_episodes'], ds.tasks)"

clean:
	rm -rf $(VENV) target python/dexman/*.so
