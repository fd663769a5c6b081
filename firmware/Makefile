# OpenBot-Fleet robot firmware (ATmega328P @ 16 MHz).
#
#   make            AVR ELF + HEX (+ size check) and the simavr harness
#   make test       the above, the host unit tests (Check) and a 5 s fuzz smoke run
#   make fuzz       the full bounded fuzz run of the parser (FUZZ_SECONDS, 60 s)
#   make size       the flash/RAM report
#   make clean
#
# Every output goes to build/.

BUILD      := build
CORE_SRC   := $(wildcard src/core/*.c)
AVR_SRC    := $(wildcard src/avr/*.c)
CORE_HDR   := $(wildcard src/core/*.h)
AVR_HDR    := $(wildcard src/avr/*.h)

# ---------------------------------------------------------------- AVR
MCU        := atmega328p
F_CPU      := 16000000UL
AVR_CC     := avr-gcc
AVR_OBJCOPY:= avr-objcopy
AVR_SIZE   := avr-size
AVR_CFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=gnu11 -Wall -Wextra -Werror \
              -ffunction-sections -fdata-sections -fshort-enums
AVR_LDFLAGS:= -mmcu=$(MCU) -Wl,--gc-sections
ELF        := $(BUILD)/openbot_fleet.elf
HEX        := $(BUILD)/openbot_fleet.hex
FLASH_MAX  := 32768
RAM_MAX    := 2048
# Static RAM (.data + .bss) must leave this much for the stack.
STACK_RESERVE := 256

# ---------------------------------------------------------------- host
CC         ?= cc
HOST_CFLAGS:= -std=c11 -O1 -g -Wall -Wextra -Werror -Wconversion -Isrc/core
CHECK_FLAGS:= $(shell pkg-config --cflags --libs check 2>/dev/null || echo -lcheck -lsubunit -lm -lrt -pthread)
UNIT       := $(BUILD)/unit_tests
TEST_SRC   := $(wildcard tests/*.c)

SIMAVR_INC := /usr/include/simavr
EMU        := $(BUILD)/obemu
EMU_CFLAGS := -std=gnu11 -O2 -g -Wall -Wextra -Werror -I$(SIMAVR_INC) -Isrc/core

CLANG      ?= clang
FUZZ       := $(BUILD)/fuzz_parser
FUZZ_SECONDS ?= 60
HAVE_CLANG := $(shell command -v $(CLANG) >/dev/null 2>&1 && echo yes)

.PHONY: all avr size emu unit test fuzz fuzz-smoke clean

all: avr emu

avr: $(ELF) $(HEX) size

$(BUILD):
	mkdir -p $(BUILD)

$(ELF): $(CORE_SRC) $(AVR_SRC) $(CORE_HDR) $(AVR_HDR) | $(BUILD)
	$(AVR_CC) $(AVR_CFLAGS) $(AVR_LDFLAGS) -o $@ $(CORE_SRC) $(AVR_SRC)

$(HEX): $(ELF)
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@

# Flash = .text + .data (initialisers live in flash); RAM = .data + .bss.
size: $(ELF)
	@$(AVR_SIZE) -A $(ELF) | awk -v fmax=$(FLASH_MAX) -v rmax=$(RAM_MAX) -v rsv=$(STACK_RESERVE) ' \
	  $$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} \
	  END { f=t+d; r=d+b; \
	    printf "size: flash %d / %d bytes (%.1f%%), RAM %d / %d bytes (%.1f%%, %d left for the stack)\n", \
	      f, fmax, 100*f/fmax, r, rmax, 100*r/rmax, rmax-r; \
	    if (f > fmax) { print "size: FLASH OVERFLOW"; exit 1 } \
	    if (r > rmax - rsv) { print "size: RAM over budget (need " rsv " bytes of stack)"; exit 1 } }'

emu: $(EMU)

$(EMU): emu/obemu.c src/core/sensors.c $(CORE_HDR) | $(BUILD)
	$(CC) $(EMU_CFLAGS) -o $@ emu/obemu.c src/core/sensors.c -lsimavr -lutil -lm

unit: $(UNIT)
	./$(UNIT)

$(UNIT): $(CORE_SRC) $(CORE_HDR) $(TEST_SRC) tests/tests.h | $(BUILD)
	$(CC) $(HOST_CFLAGS) -fsanitize=address,undefined -fno-sanitize-recover=undefined \
	  -o $@ $(TEST_SRC) $(CORE_SRC) $(CHECK_FLAGS)

ifeq ($(HAVE_CLANG),yes)
$(FUZZ): fuzz/fuzz_parser.c $(CORE_SRC) $(CORE_HDR) | $(BUILD)
	$(CLANG) -std=c11 -g -O1 -Wall -Wextra -Werror -Isrc/core \
	  -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined \
	  -o $@ fuzz/fuzz_parser.c $(CORE_SRC)

# Copy the seed corpus so the run's new inputs do not land in the repo.
fuzz: $(FUZZ)
	rm -rf $(BUILD)/fuzz-corpus && mkdir -p $(BUILD)/fuzz-corpus && cp fuzz/corpus/* $(BUILD)/fuzz-corpus/
	./$(FUZZ) -max_total_time=$(FUZZ_SECONDS) -max_len=512 -print_final_stats=1 \
	  -artifact_prefix=$(BUILD)/ $(BUILD)/fuzz-corpus

fuzz-smoke: $(FUZZ)
	rm -rf $(BUILD)/fuzz-smoke && mkdir -p $(BUILD)/fuzz-smoke && cp fuzz/corpus/* $(BUILD)/fuzz-smoke/
	@./$(FUZZ) -max_total_time=5 -max_len=512 -print_final_stats=1 -artifact_prefix=$(BUILD)/ \
	  $(BUILD)/fuzz-smoke > $(BUILD)/fuzz-smoke.log 2>&1 || { cat $(BUILD)/fuzz-smoke.log; exit 1; }
	@grep -E "stat::number_of_executed_units|Done" $(BUILD)/fuzz-smoke.log | sed 's/^/fuzz-smoke: /'
else
fuzz fuzz-smoke:
	@echo "fuzz: clang (with libFuzzer) not found; apt-get install clang" ; \
	  if [ "$@" = fuzz ]; then exit 1; fi
endif

test: all unit fuzz-smoke

clean:
	rm -rf $(BUILD)
