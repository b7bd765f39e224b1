# The blimp board's firmware: `make -C firmware` builds both boards' images and the host build of the
# core with its C tests, and prints flash and RAM use. Debian packages: gcc-avr avr-libc (Fio),
# gcc-arm-none-eabi libnewlib-arm-none-eabi (STM32), gcc (host); libsimavr-dev for `make simavr`.
# All warnings on and fatal: the core is C11 with no dynamic memory.
BUILD ?= build
WARN := -Wall -Wextra -Wpedantic -Wconversion -Wshadow -Werror
CSTD := -std=c11
CORE := core/board.c
CORE_H := core/board.h

AVR_MCU := atmega328p
AVR_FLAGS := -mmcu=$(AVR_MCU) -DF_CPU=8000000UL $(CSTD) -Os $(WARN) -ffunction-sections -fdata-sections \
             -Wl,--gc-sections
ARM_FLAGS := -mcpu=cortex-m3 -mthumb $(CSTD) -Os $(WARN) -ffunction-sections -fdata-sections -nostartfiles \
             --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections -T stm32f103/stm32f103ve.ld
HOST_CC ?= cc
# a board's settings, e.g. BOARD_DEFS='-DBLIMP_LINK=BB_API2 -DBLIMP_HOST64=0x0013A20040A1B2C3ULL' (README.md);
# add -B to rebuild with new ones
BOARD_DEFS ?=
# KEY=deploy/keys/v1.key: a keyed image (the file `blimp radio provision` writes, 32 hex digits). The key is
# read from the file by this Makefile into a header of the build, never put on a command line (which any
# user sees in ps), and the images holding it are built into $(BUILD)/keyed-<key file's name>, a folder
# of this user's alone (0700; every file there 0600, umask 077).
KEY ?=
ifneq ($(KEY),)
override BUILD := $(BUILD)/keyed-$(basename $(notdir $(KEY)))
KEY_H := $(BUILD)/key.h
KEY_FLAGS := -include $(KEY_H)
SECRET := umask 077;
endif

FIO := $(BUILD)/avr/blimp-fio
V2 := $(BUILD)/stm32f103/blimp-v2

.PHONY: all avr stm32 host test simavr sizes clean
all: avr stm32 test sizes

avr: $(FIO).hex
stm32: $(V2).bin

$(FIO).elf: avr/main.c $(CORE) $(CORE_H) $(KEY_H)
	@$(SECRET) mkdir -p $(dir $@)
	$(SECRET) avr-gcc $(AVR_FLAGS) $(KEY_FLAGS) $(BOARD_DEFS) -o $@ avr/main.c $(CORE)

$(FIO).hex: $(FIO).elf
	$(SECRET) avr-objcopy -O ihex -R .eeprom $< $@

$(V2).elf: stm32f103/main.c stm32f103/startup.c stm32f103/regs.h stm32f103/stm32f103ve.ld $(CORE) $(CORE_H) $(KEY_H)
	@$(SECRET) mkdir -p $(dir $@)
	$(SECRET) arm-none-eabi-gcc $(ARM_FLAGS) $(KEY_FLAGS) $(BOARD_DEFS) -o $@ stm32f103/startup.c stm32f103/main.c $(CORE)

$(V2).bin: $(V2).elf
	$(SECRET) arm-none-eabi-objcopy -O binary $< $@

# the key as the boards' BLIMP_KEY (16 comma-separated bytes), from KEY's hex digits
$(KEY_H): $(KEY)
	@umask 077; mkdir -p $(BUILD); chmod 700 $(BUILD)
	@tr -d ' \t\r\n' < $(KEY) | grep -qxE '[0-9a-fA-F]{32}' || { echo "error: KEY=$(KEY) is not a radio key (32 hex digits, as blimp radio provision writes)" >&2; exit 2; }
	@umask 077; tr -d ' \t\r\n' < $(KEY) | sed 's/\(..\)/0x\1,/g; s/,$$//; s/^/#define BLIMP_KEY /' > $@

# the core built for this host, and its C tests (the Python tests call the same source through ctypes)
host: $(BUILD)/host/test_core
$(BUILD)/host/test_core: tests/test_core.c $(CORE) $(CORE_H)
	@mkdir -p $(dir $@)
	$(HOST_CC) $(CSTD) -O2 $(WARN) -o $@ tests/test_core.c $(CORE)
test: host
	$(BUILD)/host/test_core

# the real Fio image run in simavr (tests/test_firmware_avr.py drives it over a pseudo-terminal)
simavr: $(BUILD)/simavr/blimp-avr-sim avr
$(BUILD)/simavr/blimp-avr-sim: simavr/harness.c
	@mkdir -p $(dir $@)
	$(HOST_CC) $(CSTD) -D_GNU_SOURCE -O2 -Wall -Wextra -Werror -I/usr/include/simavr -o $@ simavr/harness.c \
	    -lsimavr

# bench/firmware_mac.py: the MAC's cost on the Fio's AVR
$(BUILD)/bench/mac_avr.elf: bench/mac_avr.c $(CORE) $(CORE_H)
	@mkdir -p $(dir $@)
	avr-gcc $(AVR_FLAGS) -o $@ bench/mac_avr.c $(CORE)

# flash and RAM of each image against its chip (ATmega328P 32 KB / 2 KB; STM32F103VET6 512 KB / 64 KB)
sizes: avr stm32
	@avr-size $(FIO).elf | awk 'NR == 2 { printf "Fio (ATmega328P):   flash %6d of  32768 bytes (%4.1f %%), RAM %5d of  2048 bytes (%4.1f %%) before the stack\n", $$1 + $$2, 100 * ($$1 + $$2) / 32768, $$2 + $$3, 100 * ($$2 + $$3) / 2048 }'
	@arm-none-eabi-size $(V2).elf | awk 'NR == 2 { printf "V2 (STM32F103VET6): flash %6d of 524288 bytes (%4.1f %%), RAM %5d of 65536 bytes (%4.1f %%) before the stack\n", $$1 + $$2, 100 * ($$1 + $$2) / 524288, $$2 + $$3, 100 * ($$2 + $$3) / 65536 }'

clean:
	rm -rf $(BUILD)
