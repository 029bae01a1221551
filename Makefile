# Two-command set-up: `make demo` and `make test` work on a fresh machine.
PY      ?= python3
VENV    ?= .venv
VPY     := $(VENV)/bin/python
VPIP    := $(VPY) -m pip
STAMP   := $(VENV)/.installed
SYSLIBS := libusb-1.0-0 libgl1 libegl1 libxkbcommon0 libxkbcommon-x11-0 libdbus-1-3 libfontconfig1 libglib2.0-0 xvfb xauth libxcb-cursor0 libxcb-icccm4 libxcb-keysyms1 libxcb-shape0 libxcb-xinerama0 libxcb-randr0 libxcb-render-util0 libxcb-image0 libgomp1

.PHONY: install demo test bench syslibs clean

# Debian packages the runtime needs (open3d/depthai need libusb, Qt needs xcb/egl, GL tests xvfb).
syslibs:
	@missing=""; for p in $(SYSLIBS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing system packages:$$missing"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing) >/dev/null || echo "warning: could not install:$$missing"; \
	  else echo "warning: missing system packages (install them with apt-get):$$missing"; fi; \
	fi

$(STAMP): pyproject.toml
	$(MAKE) --no-print-directory syslibs
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPIP) install -q --upgrade pip
	# torch first and pinned: a looser requirement pulls a multi-GB CUDA build.
	$(VPIP) install -q torch==2.13.0
	$(VPIP) install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

demo: install
	$(VENV)/bin/capture demo

# The suite in two parts: the bulk on TEST_WORKERS processes (whole files per worker, so
# module fixtures are built once), then the timing-sensitive tests (marker `serial`) alone.
TEST_WORKERS ?= 2
test: install
	@rc=0; \
	$(VPY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not serial" || rc=$$?; \
	$(VPY) -m pytest -q -m serial || rc=$$?; \
	exit $$rc

bench: install
	$(VPY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) build *.egg-info
