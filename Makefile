# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= demo_out

.PHONY: demo test bootstrap clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@$(PY) -c "import open3d" 2>/dev/null || { \
	  echo "open3d needs libusb-1.0-0: installing it with apt-get"; \
	  (apt-get update -qq && apt-get install -y -qq libusb-1.0-0 libgomp1) >/dev/null; \
	  $(PY) -c "import open3d"; }
	@command -v xvfb-run >/dev/null || { \
	  echo "installing xvfb so the interactive viewer is tested in a virtual window"; \
	  (apt-get update -qq && apt-get install -y -qq xvfb xauth) >/dev/null 2>&1 || echo "xvfb not installed: the window test will be skipped"; }
	@ldconfig -p | grep -q 'libEGL.so.1 ' || { \
	  echo "installing Mesa's EGL for offscreen rendering"; \
	  (apt-get update -qq && apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri) >/dev/null 2>&1 || echo "Mesa EGL not installed: rendering tests will be skipped"; }
	@command -v espeak-ng >/dev/null || { \
	  echo "installing espeak-ng (text to speech and phonemes for words outside the lexicon)"; \
	  (apt-get update -qq && apt-get install -y -qq espeak-ng) >/dev/null 2>&1 || echo "espeak-ng not installed: --speak and the pronunciation fallback will be unavailable"; }
	@if command -v node >/dev/null && command -v npm >/dev/null; then \
	  test -d $(VENV)/node/node_modules/gltf-validator || { \
	    echo "installing the Khronos glTF validator (npm gltf-validator) into $(VENV)/node"; \
	    timeout 300 npm install --prefix $(VENV)/node --no-audit --no-fund --silent gltf-validator >/dev/null 2>&1 \
	      || echo "gltf-validator not installed: the glTF validation test will be skipped"; }; \
	else echo "node/npm not found: the glTF validation test will be skipped"; fi
	touch $(STAMP)

bootstrap: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/lipcap demo --out $(OUT)

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile -p no:dash tests

clean:
	rm -rf $(VENV) $(OUT)
