# Two commands do all the set-up: `make sim` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: test sim lint typecheck pytest bench clean system-deps firmware firmware-check detector

# pyrealsense2 loads libusb-1.0 at import; a clean machine lacks it. Installed with apt-get
# when ldconfig does not know it (as root, or through sudo); elsewhere a warning. The
# dashboard's browser test drives Debian's chromium (never a browser download of
# Playwright's): installed the same way when /usr/bin/chromium is missing (apt-get update
# first if the package is unknown); quiet, but apt-get's errors are shown.
system-deps:
	@[ -x /usr/bin/chromium ] || { \
	  if command -v apt-get >/dev/null 2>&1; then \
	    SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	    echo "installing chromium"; \
	    export DEBIAN_FRONTEND=noninteractive; \
	    $$SUDO apt-get install -y -qq --no-install-recommends chromium >/dev/null 2>/tmp/harvestd-apt.err || \
	    { $$SUDO apt-get update -qq >/dev/null && \
	      $$SUDO apt-get install -y -qq --no-install-recommends chromium >/dev/null; } || \
	    { cat /tmp/harvestd-apt.err >&2; exit 1; }; \
	  else echo "warning: /usr/bin/chromium is missing and apt-get is not available:" \
	    "the dashboard's browser test will be skipped; install chromium"; fi; }
	@ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0' || { \
	  if command -v apt-get >/dev/null 2>&1; then \
	    SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	    $$SUDO apt-get install -y --no-install-recommends libusb-1.0-0 >/dev/null 2>&1 || \
	    { $$SUDO apt-get update >/dev/null && \
	      $$SUDO apt-get install -y --no-install-recommends libusb-1.0-0 >/dev/null; }; \
	  else echo "warning: libusb-1.0 is missing and apt-get is not available:" \
	    "the RealSense tests will fail; install libusb-1.0 with your package manager"; fi; }

# The firmware's toolchains and simulator (docs/firmware.md): avr-gcc and avr-libc build the
# Uno's image, simavr runs it in the tests, arm-none-eabi-gcc compiles the Teensy's layer.
# Installed with apt-get when dpkg lacks one (apt-get update first if a package is unknown);
# quiet, but apt-get's errors are shown.
FIRMWARE_DEBS := gcc-avr avr-libc binutils-avr simavr libsimavr-dev gcc-arm-none-eabi \
                 libnewlib-arm-none-eabi
.PHONY: firmware-deps
firmware-deps:
	@missing=$$(for p in $(FIRMWARE_DEBS); do \
	  dpkg-query -W -f='$${Status}\n' $$p 2>/dev/null | grep -q 'ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  if command -v apt-get >/dev/null 2>&1; then \
	    SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	    echo "installing $$missing"; \
	    export DEBIAN_FRONTEND=noninteractive; \
	    $$SUDO apt-get install -y -qq --no-install-recommends $$missing >/dev/null 2>/tmp/harvestd-apt.err || \
	    { $$SUDO apt-get update -qq >/dev/null && \
	      $$SUDO apt-get install -y -qq --no-install-recommends $$missing >/dev/null; } || \
	    { cat /tmp/harvestd-apt.err >&2; exit 1; }; \
	  else echo "error: missing $$missing and apt-get is not available" >&2; exit 1; fi; fi

# The Uno's .hex (flash and RAM against the ATmega328P's budget), the core and the Teensy layer
# for the Cortex-M4F, the core's host unit tests and the simavr harness (firmware/Makefile).
firmware: firmware-deps
	$(MAKE) --no-print-directory -C firmware all

firmware-check: firmware
	$(MAKE) --no-print-directory -C firmware check

# Tested on pip, not python: a venv made where ensurepip was missing (Debian's python3-venv)
# has no pip, and is made again once it is there.
$(STAMP): pyproject.toml | system-deps
	test -x $(BIN)/pip || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,plot,realsense]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check harvestd tests bench
	$(BIN)/ruff format --check harvestd tests bench

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP) system-deps firmware
	$(BIN)/pytest

test: lint typecheck firmware-check pytest

sim: $(STAMP)
	$(BIN)/harvestd sim

# The benchmarks, each under nice -n 10, then docs/performance.md from their JSON
# (bench/publish.py). BENCH=quick (the default): a few minutes each; BENCH=all adds the long
# ones (the perception benchmarks need ../shared/data; the fault table and the socket load
# rewrite docs/safety.md, and so does the soak, in ~30 min); BENCH="harvest sim_speed" runs just
# those. A benchmark that fails does not stop the others; its section keeps its last figures,
# and make fails at the end naming it.
BENCH_QUICK := paper_table harvest loop_timing sim_speed serial_link firmware picklog_insert
BENCH_ALL   := $(BENCH_QUICK) detect_real localize_sim fault_table socket_load soak
BENCH_DOC   := socket_load soak
BENCH       ?= quick
BENCH_RUN   := $(if $(filter quick,$(BENCH)),$(BENCH_QUICK),$(if $(filter all,$(BENCH)),$(BENCH_ALL),$(BENCH)))
ifneq ($(filter bench,$(MAKECMDGOALS)),)
ifneq ($(filter-out $(BENCH_ALL),$(BENCH_RUN)),)
  $(error BENCH: no benchmark $(filter-out $(BENCH_ALL),$(BENCH_RUN)); quick, all, or of $(BENCH_ALL))
endif
endif

bench: $(STAMP) $(if $(filter firmware,$(BENCH_RUN)),firmware)
	@failed=; for b in $(BENCH_RUN); do \
	  case " $(BENCH_DOC) " in *" $$b "*) args=--write-doc;; *) args=;; esac; \
	  echo "nice -n 10 $(BIN)/python bench/$$b.py $$args"; \
	  nice -n 10 $(BIN)/python bench/$$b.py $$args || failed="$$failed $$b"; \
	done; \
	$(BIN)/python bench/publish.py; \
	if [ -n "$$failed" ]; then echo "bench: failed:$$failed (their sections are as they were)" >&2; \
	  exit 1; fi

# The learned apple detector, trained from scratch on the CPU (about 90 min on 2 cores) with the
# recipe of the shipped model, then copied into the package. Needs ../shared/data/applebbch81.
# The train extra (torch, CPU build) is installed here only: `make test` never installs it.
DETECTOR_ARGS ?= --minutes 88 --steps 100000 --threads 1
detector: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[train]'
	nice -n 5 $(BIN)/python -m harvestd.training.train --out build/detector $(DETECTOR_ARGS)
	cp build/detector/apple_detector.onnx harvestd/perception/models/apple_detector.onnx

clean:
	rm -rf $(VENV) .mypy_cache .pytest_cache .ruff_cache build *.egg-info firmware/build
