# Two commands do all the set-up: `make sim` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# Two stamps: what a harvest needs (`make sim`: the package alone, no system packages), and
# everything else the tests and the tools need (`make test`: the extras, the system packages).
RUN_STAMP := $(VENV)/.installed-run
STAMP     := $(VENV)/.installed

.PHONY: test sim lint typecheck pytest bench clean system-deps firmware firmware-check detector

# System packages, through tools/apt-install (apt-get, as root or with sudo; quiet, but
# apt-get's output is shown when it fails). pyrealsense2 loads libusb-1.0 at import; a clean
# machine lacks it. The dashboard's browser test drives Debian's chromium (never a browser
# download of Playwright's). Where apt-get is not available, a warning: those tests skip.
system-deps:
	@[ -x /usr/bin/chromium ] || WHY="the dashboard's browser test will be skipped" \
	  tools/apt-install chromium || [ $$? = 2 ]
	@ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0' || \
	  WHY="the RealSense tests will fail" tools/apt-install libusb-1.0-0 || [ $$? = 2 ]

# The firmware's toolchains and simulator (docs/firmware.md): avr-gcc and avr-libc build the
# Uno's image, simavr runs it in the tests, arm-none-eabi-gcc compiles the Teensy's layer.
FIRMWARE_DEBS := gcc-avr avr-libc binutils-avr simavr libsimavr-dev gcc-arm-none-eabi \
                 libnewlib-arm-none-eabi
.PHONY: firmware-deps
firmware-deps:
	@WHY="the firmware cannot be built" tools/apt-install $(FIRMWARE_DEBS)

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

# The extras: dev (the tests and the checkers), plot (report figures), realsense (the camera),
# campaign (harvestd campaign: Dask, Parquet).
$(STAMP): $(RUN_STAMP) | system-deps
	$(BIN)/python -m pip install --quiet -e '.[dev,plot,realsense,campaign]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check harvestd tests bench
	$(BIN)/ruff format --check harvestd tests bench

typecheck: $(STAMP)
	$(BIN)/mypy

# The tests on virtual time in PYTEST_JOBS processes (a module's tests in one, for its fixtures),
# then those paced by the wall clock, among themselves only: they mostly wait on a daemon or a
# pty, and no test that keeps a core busy takes the CPU from them.
PYTEST_JOBS ?= 2
pytest: $(STAMP) system-deps firmware
	$(BIN)/pytest -m "not wallclock" -n $(PYTEST_JOBS) --dist loadfile
	$(BIN)/pytest -m wallclock -n $(PYTEST_JOBS) --dist load

test: lint typecheck firmware-check pytest

sim: $(RUN_STAMP)
	$(BIN)/harvestd sim

# The benchmarks, each under nice -n 10, then docs/performance.md from their JSON
# (bench/publish.py). BENCH=quick (the default): a few minutes each; BENCH=all adds the long
# ones (the perception benchmarks need ../shared/data; the fault table and the socket load
# rewrite docs/safety.md, and so does the soak, in ~30 min); BENCH="harvest sim_speed" runs just
# those. A benchmark that fails does not stop the others; its section keeps its last figures,
# and make fails at the end naming it.
BENCH_QUICK := paper_table harvest loop_timing sim_speed serial_link firmware calibrate picklog_insert cli_start
BENCH_ALL   := $(BENCH_QUICK) detect_real localize_sim fault_table socket_load soak campaign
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

# The learned apple detector, trained from scratch on the CPU (about 130 min on 2 cores) with the
# recipe of the shipped model, then copied into the package. Needs ../shared/data/applebbch81.
# The train extra (torch, CPU build) is installed here only: `make test` never installs it.
DETECTOR_ARGS ?= --minutes 128 --steps 100000 --threads 1
detector: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[train]'
	nice -n 5 $(BIN)/python -m harvestd.training.train --out build/detector $(DETECTOR_ARGS)
	cp build/detector/apple_detector.onnx harvestd/perception/models/apple_detector.onnx

clean:
	rm -rf $(VENV) .mypy_cache .pytest_cache .ruff_cache build *.egg-info firmware/build
