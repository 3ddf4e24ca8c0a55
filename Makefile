# Two commands do all the set-up: `make sim` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# Two stamps: what a harvest needs (`make sim`: the package alone, no system packages), and
# everything else the tests and the tools need (`make test`: the extras, the system packages).
RUN_STAMP := $(VENV)/.installed-run
STAMP     := $(VENV)/.installed

.PHONY: test sim lint typecheck pytest bench clean system-deps firmware firmware-check detector

# pyrealsense2 loads libusb-1.0 at import; a clean machine lacks it. Installed with apt-get
# when ldconfig does not know it (as root, or through sudo); elsewhere a warning. Quiet, but
# when apt-get fails its output is shown.
system-deps:
	@ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0' || { \
	  if command -v apt-get >/dev/null 2>&1; then \
	    SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	    export DEBIAN_FRONTEND=noninteractive; log=$$(mktemp); echo "installing libusb-1.0-0"; \
	    $$SUDO apt-get install -y --no-install-recommends libusb-1.0-0 >$$log 2>&1 || \
	    { $$SUDO apt-get update >>$$log 2>&1 && \
	      $$SUDO apt-get install -y --no-install-recommends libusb-1.0-0 >>$$log 2>&1; } || \
	    { cat $$log >&2; rm -f $$log; exit 1; }; rm -f $$log; \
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
	    export DEBIAN_FRONTEND=noninteractive; log=$$(mktemp); \
	    $$SUDO apt-get install -y -qq --no-install-recommends $$missing >$$log 2>&1 || \
	    { $$SUDO apt-get update -qq >>$$log 2>&1 && \
	      $$SUDO apt-get install -y -qq --no-install-recommends $$missing >>$$log 2>&1; } || \
	    { cat $$log >&2; rm -f $$log; exit 1; }; rm -f $$log; \
	  else echo "error: missing $$missing and apt-get is not available" >&2; exit 1; fi; fi

# The Uno's .hex (flash and RAM against the ATmega328P's budget), the core and the Teensy layer
# for the Cortex-M4F, the core's host unit tests and the simavr harness (firmware/Makefile).
firmware: firmware-deps
	$(MAKE) --no-print-directory -C firmware all

firmware-check: firmware
	$(MAKE) --no-print-directory -C firmware check

# Tested on pip, not python: a venv made where ensurepip was missing (Debian's python3-venv)
# has no pip, and is made again once it is there.
$(RUN_STAMP): pyproject.toml
	test -x $(BIN)/pip || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	touch $(RUN_STAMP)

# The extras: dev (the tests and the checkers), plot (report figures), realsense (the camera).
$(STAMP): $(RUN_STAMP) | system-deps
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

sim: $(RUN_STAMP)
	$(BIN)/harvestd sim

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
