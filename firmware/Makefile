# The firmware of both boards (docs/firmware.md). From the top: `make firmware`, `make test`.
#   all       the Uno's .hex (with its flash/RAM against the budget), the Teensy layer and the
#             core compiled for the Cortex-M4F, the host unit tests and the simavr harness
#   check     the host unit tests, run
BUILD   := build
CORE    := core/protocol.cpp core/board.cpp
PULSE   := $(CORE) core/pulse_board.cpp
COUNTER := $(CORE) core/counter_board.cpp
HEADERS := $(wildcard core/*.h avr/*.h host/*.h)
WARN    := -Wall -Wextra -Werror
CXXSTD  := -std=c++17 -fno-exceptions -fno-rtti -fno-threadsafe-statics

# The Uno. BAUD is the line rate the image runs at: drivers.pulse_board.baud must match
# (configs/robot.yaml: 115200; `make firmware BAUD=1000000` for 1,000,000).
BAUD          ?= 115200
AVR_CXX       := avr-g++
AVR_FLAGS     := -mmcu=atmega328p -DF_CPU=16000000UL -DBAUD=$(BAUD)UL -Os $(CXXSTD) $(WARN) \
                 -ffunction-sections -fdata-sections
FLASH_BUDGET  := 30720
RAM_BUDGET    := 1536

# The Teensy 3.6 (MK66FX1M0, Cortex-M4F): compiled, not linked (Teensyduino links it).
ARM_CXX   := arm-none-eabi-g++
ARM_FLAGS := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -Os $(CXXSTD) $(WARN) \
             -ffreestanding -Icore -Iteensy/check
ARM_OBJS  := $(patsubst %.cpp,$(BUILD)/arm/%.o,$(COUNTER) core/pulse_board.cpp teensy/counter_board.cpp)

HOST_CXX   ?= g++
HOST_FLAGS := -std=c++17 -O1 -g $(WARN)

.PHONY: all check hex arm harness clean teensy-sketch bench-elfs

all: hex arm $(BUILD)/test_core harness

hex: $(BUILD)/pulse_board.hex $(BUILD)/pulse_board.size
	@cat $(BUILD)/pulse_board.size

$(BUILD)/pulse_board.elf: $(PULSE) avr/main.cpp $(HEADERS) | $(BUILD)
	$(AVR_CXX) $(AVR_FLAGS) -Wl,--gc-sections $(PULSE) avr/main.cpp -o $@

# For bench/firmware.py: the image at 1,000,000 baud, and one whose ceiling is raised to find
# the highest clean step rate.
bench-elfs: $(BUILD)/bench/pulse_board_1000000.elf $(BUILD)/bench/pulse_board_unlimited.elf

$(BUILD)/bench/pulse_board_1000000.elf: $(PULSE) avr/main.cpp $(HEADERS)
	@mkdir -p $(dir $@)
	$(AVR_CXX) $(subst -DBAUD=$(BAUD)UL,-DBAUD=1000000UL,$(AVR_FLAGS)) -Wl,--gc-sections $(PULSE) avr/main.cpp -o $@

$(BUILD)/bench/pulse_board_unlimited.elf: $(PULSE) avr/main.cpp $(HEADERS)
	@mkdir -p $(dir $@)
	$(AVR_CXX) $(AVR_FLAGS) -DMAX_STEP_RATE=1000000UL -Wl,--gc-sections $(PULSE) avr/main.cpp -o $@

$(BUILD)/pulse_board.hex: $(BUILD)/pulse_board.elf
	avr-objcopy -O ihex -R .eeprom $< $@

# Flash = .text + .data (the initialisers), static RAM = .data + .bss + .noinit.
$(BUILD)/pulse_board.size: $(BUILD)/pulse_board.elf
	@avr-size -A $< | awk -v fb=$(FLASH_BUDGET) -v rb=$(RAM_BUDGET) ' \
	  $$1 == ".text" { text = $$2 } $$1 == ".data" { data = $$2 } \
	  $$1 == ".bss" { bss = $$2 } $$1 == ".noinit" { noinit = $$2 } \
	  END { flash = text + data; ram = data + bss + noinit; \
	    printf "pulse board (ATmega328P, %s baud): flash %d of 32768 bytes (budget %d), static RAM %d of 2048 bytes (budget %d)\n", \
	      "$(BAUD)", flash, fb, ram, rb; \
	    if (flash > fb || ram > rb) { print "error: over the budget"; exit 1 } }' > $@.tmp; \
	  status=$$?; if [ $$status = 0 ]; then mv $@.tmp $@; else cat $@.tmp; rm -f $@.tmp; exit 1; fi

arm: $(ARM_OBJS)
	@echo "core + Teensy layer: compiled for Cortex-M4F ($(words $(ARM_OBJS)) objects, -Werror)"

$(BUILD)/arm/%.o: %.cpp $(HEADERS) teensy/check/Arduino.h
	@mkdir -p $(dir $@)
	$(ARM_CXX) $(ARM_FLAGS) -c $< -o $@

$(BUILD)/test_core: $(CORE) core/pulse_board.cpp core/counter_board.cpp tests/test_core.cpp $(HEADERS) | $(BUILD)
	$(HOST_CXX) $(HOST_FLAGS) -fsanitize=address,undefined $(CORE) core/pulse_board.cpp \
	  core/counter_board.cpp tests/test_core.cpp -o $@

check: $(BUILD)/test_core
	./$(BUILD)/test_core

# The Teensyduino sketch folder: the layer and the core side by side (docs/firmware.md).
teensy-sketch: | $(BUILD)
	rm -rf $(BUILD)/counter_board && mkdir -p $(BUILD)/counter_board
	cp teensy/counter_board.cpp $(BUILD)/counter_board/counter_board.ino
	cp core/protocol.* core/board.* core/counter_board.* $(BUILD)/counter_board/
	@echo "open $(BUILD)/counter_board/counter_board.ino in the Arduino IDE with Teensyduino"

# The firmware-in-the-loop harness: simavr running the .elf, and the counter core for the host.
harness: $(BUILD)/avr_harness

$(BUILD)/avr_harness: sim/harness.cpp $(COUNTER) $(HEADERS) | $(BUILD)
	$(HOST_CXX) $(HOST_FLAGS) -O2 sim/harness.cpp $(COUNTER) -lsimavr -lsimavrparts -lutil -o $@

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)
