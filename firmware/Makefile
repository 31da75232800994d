# Build the Arduino Uno firmware and the simavr harness that runs it.
#
#   make -C firmware all     toolchain (installed when missing), firmware ELF/HEX, harness
#   make -C firmware clean
#
# The firmware is built by Debian's arduino-mk (echo_triplet/Makefile); the
# same ELF is flashed to a real board (make -C firmware upload PORT=/dev/ttyACM0)
# and run by the simulated board (sim/build/echo_sim).

DEBIAN_PACKAGES := gcc-avr avr-libc arduino-core-avr arduino-mk simavr libsimavr-dev libsimavrparts1 pkg-config
FIRMWARE_ELF    := build-uno/echo_triplet.elf
FIRMWARE_HEX    := build-uno/echo_triplet.hex
SIM             := sim/build/echo_sim
CC              ?= cc
SIM_CFLAGS      := -O2 -Wall -Wextra -std=gnu11
# libsimavr.pc lists libelf as a private requirement whose .pc file (libelf-dev)
# is not needed for a shared link: fall back to the Debian include path.
SIMAVR_CFLAGS    = $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS     := -lsimavr
SUDO            := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: all toolchain firmware sim clean upload

all: toolchain firmware sim

## Install the Debian packages that are missing (apt-get update once, then install).
toolchain:
	@missing=""; \
	for p in $(DEBIAN_PACKAGES); do \
	  dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "firmware: installing missing Debian packages:$$missing"; \
	  $(SUDO) apt-get update && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y --no-install-recommends $$missing; \
	else \
	  echo "firmware: Debian toolchain present"; \
	fi

firmware: toolchain
	$(MAKE) -C echo_triplet OBJDIR=$(CURDIR)/build-uno
	@test -f $(FIRMWARE_ELF) && test -f $(FIRMWARE_HEX)

sim: $(SIM)

$(SIM): sim/echo_sim.c | toolchain
	mkdir -p sim/build
	$(CC) $(SIM_CFLAGS) $(SIMAVR_CFLAGS) -o $@ sim/echo_sim.c $(SIMAVR_LIBS)

upload: firmware
	$(MAKE) -C echo_triplet OBJDIR=$(CURDIR)/build-uno upload MONITOR_PORT=$(PORT)

clean:
	rm -rf build-uno sim/build
