# SeReS reference firmware (ATmega128L @ 4 MHz) and its simavr harness.
#
#   make                 build the release image build/seres.elf (+ .hex, .eep) and print avr-size
#   make test-image      build the test image build/test/seres-test.elf (release + test hooks, e.g. 0x1F STALL;
#                        for the simulator only, never to be flashed)
#   make sim             build the simulator harness, sim/build/seres-sim
#   make flash PORT=/dev/ttyUSB0 [PROGRAMMER=avrisp2]   program a real module with avrdude
#   make clean

MCU        ?= atmega128
F_CPU      ?= 4000000UL
BUILD      := build
TESTBUILD  := build/test
SIMBUILD   := sim/build
VECTORS    := ../protocol/vectors.json
PORT       ?= /dev/ttyUSB0
PROGRAMMER ?= avrisp2
AVRDUDE_MCU ?= m128

CC      := avr-gcc
OBJCOPY := avr-objcopy
SIZE    := avr-size
CFLAGS  := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=gnu11 -Wall -Wextra -Wno-unused-parameter \
           -ffunction-sections -fdata-sections -fshort-enums -I$(BUILD) -Isrc -g
TEST_CFLAGS := $(CFLAGS) -DSERES_TEST_HOOKS=1
LDFLAGS := -mmcu=$(MCU) -Wl,--gc-sections -Wl,-Map,$(BUILD)/seres.map
LDLIBS  := -lm

SRCS := $(wildcard src/*.c)
OBJS := $(patsubst src/%.c,$(BUILD)/%.o,$(SRCS))
TEST_OBJS := $(patsubst src/%.c,$(TESTBUILD)/%.o,$(SRCS))
HDRS := $(wildcard src/*.h) $(BUILD)/schema.h

.PHONY: all sim flash clean size test-image
all: $(BUILD)/seres.elf $(BUILD)/seres.hex $(BUILD)/seres.eep size

# The test image: the same sources with SERES_TEST_HOOKS, in its own directory. The release image
# (build/seres.elf, .hex, what `make flash` writes) never contains the hooks.
test-image: $(TESTBUILD)/seres-test.elf

$(BUILD):
	@mkdir -p $(BUILD)

# The schema hash is compiled in from the golden vectors, so the firmware can never drift from them.
$(BUILD)/schema.h: $(VECTORS) | $(BUILD)
	@hash=$$(sed -n 's/^ *"schema_hash": *"\(0x[0-9A-Fa-f]\{8\}\)".*/\1/p' $(VECTORS)); \
	 test -n "$$hash" || { echo "schema_hash not found in $(VECTORS)" >&2; exit 1; }; \
	 printf '/* generated from protocol/vectors.json */\n#define SCHEMA_HASH %sUL\n' "$$hash" > $@

$(BUILD)/%.o: src/%.c $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -c -o $@ $<

$(BUILD)/seres.elf: $(OBJS)
	$(CC) $(LDFLAGS) -o $@ $^ $(LDLIBS)

$(TESTBUILD)/%.o: src/%.c $(HDRS)
	@mkdir -p $(TESTBUILD)
	$(CC) $(TEST_CFLAGS) -c -o $@ $<

$(TESTBUILD)/seres-test.elf: $(TEST_OBJS)
	$(CC) -mmcu=$(MCU) -Wl,--gc-sections -Wl,-Map,$(TESTBUILD)/seres-test.map -o $@ $^ $(LDLIBS)

$(BUILD)/seres.hex: $(BUILD)/seres.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

$(BUILD)/seres.eep: $(BUILD)/seres.elf
	$(OBJCOPY) -O ihex -j .eeprom --set-section-flags=.eeprom=alloc,load --change-section-lma .eeprom=0 \
	    --no-change-warnings $< $@

size: $(BUILD)/seres.elf
	@$(SIZE) -C --mcu=$(MCU) $< 2>/dev/null || $(SIZE) $<

# --- simulator harness (host C, libsimavr + libsimavrparts) -----------------------------------
SIM_CFLAGS := -O2 -g -Wall -Wextra -Wno-unused-parameter -std=gnu11 $(shell pkg-config --cflags simavr simavrparts 2>/dev/null)
SIM_LIBS   := $(shell pkg-config --libs simavr simavrparts 2>/dev/null || echo -lsimavr -lsimavrparts) -lelf -lutil -lm -lpthread

sim: $(SIMBUILD)/seres-sim

$(SIMBUILD)/seres-sim: sim/harness.c
	@mkdir -p $(SIMBUILD)
	cc $(SIM_CFLAGS) -o $@ $< $(SIM_LIBS)

# --- programming a real module (not exercised by the tests) ------------------------------------
flash: $(BUILD)/seres.hex
	avrdude -p $(AVRDUDE_MCU) -c $(PROGRAMMER) -P $(PORT) -U flash:w:$(BUILD)/seres.hex:i

clean:
	rm -rf $(BUILD) $(SIMBUILD)
