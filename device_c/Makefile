# The nxtway device library, its example device and its tests; `make BUILD=/tmp/x` builds elsewhere.
CC ?= gcc
CFLAGS ?= -std=c99 -Wall -Wextra -pedantic -Werror -O2
SANITIZE = -fsanitize=address,undefined -fno-sanitize-recover=all -g
BUILD ?= build
FUZZ_INPUTS ?= 20000

LIB_SRC = $(wildcard src/*.c)
LIB_OBJ = $(patsubst src/%.c,$(BUILD)/%.o,$(LIB_SRC))
HDR = include/nxtway_device.h

.PHONY: all lib example fuzz test clean
all: lib example fuzz test

lib: $(BUILD)/libnxtway_device.a
example: $(BUILD)/pty_device
fuzz: $(BUILD)/fuzz_decoder

test: $(BUILD)/codec_check $(BUILD)/fuzz_decoder
	$(BUILD)/codec_check --selftest
	$(BUILD)/fuzz_decoder $(FUZZ_INPUTS)

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/%.o: src/%.c $(HDR) | $(BUILD)
	$(CC) $(CFLAGS) -Iinclude -c $< -o $@

$(BUILD)/libnxtway_device.a: $(LIB_OBJ)
	ar rcs $@ $^

$(BUILD)/pty_device: examples/pty_device.c examples/plant.c examples/plant.h $(BUILD)/libnxtway_device.a
	$(CC) $(CFLAGS) -Iinclude -Iexamples examples/pty_device.c examples/plant.c $(BUILD)/libnxtway_device.a -lm -o $@

$(BUILD)/codec_check: test/codec_check.c $(BUILD)/libnxtway_device.a
	$(CC) $(CFLAGS) -Iinclude test/codec_check.c $(BUILD)/libnxtway_device.a -o $@

$(BUILD)/fuzz_decoder: fuzz/fuzz_decoder.c $(LIB_SRC) $(HDR) | $(BUILD)
	$(CC) $(CFLAGS) $(SANITIZE) -Iinclude fuzz/fuzz_decoder.c $(LIB_SRC) -o $@

clean:
	rm -rf $(BUILD)
