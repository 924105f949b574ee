# Both targets create or reuse .venv and install everything they need, system packages included.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
DEMO_OUT ?= demo_out

.PHONY: demo test sysdeps clean bench

# System packages: libusb-1.0-0 (open3d), EGL/GL (off-screen rendering), cloudcompare (the
# second PLY reader the tests use, run headless), chromium (renders the HTML report headless in
# its test), xvfb + x11-utils (a virtual display for the interactive `view` test). Installed only
# when one is missing.
SYSPKGS := libusb-1.0-0 libgl1 libegl1 libgomp1 cloudcompare chromium xvfb x11-utils

sysdeps:
	@missing=""; for p in $(SYSPKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "installing system packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

$(STAMP): pyproject.toml | sysdeps
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test]"
	@touch $@

demo: sysdeps $(STAMP)
	$(VENV)/bin/damagemap demo --out $(DEMO_OUT)

test: sysdeps $(STAMP)
	$(PY) -m pytest -q -n 2 -p no:cacheprovider

bench: sysdeps $(STAMP)
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(DEMO_OUT) .pytest_cache build *.egg-info
