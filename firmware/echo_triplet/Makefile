# arduino-mk build of the sketch for an Arduino Uno (Debian's arduino-mk,
# arduino-core-avr, gcc-avr, avr-libc). Usually driven by ../Makefile.
BOARD_TAG     = uno
TARGET        = echo_triplet
ARDUINO_DIR  ?= /usr/share/arduino
ARDMK_DIR    ?= /usr/share/arduino
AVR_TOOLS_DIR ?= /usr
OBJDIR       ?= $(CURDIR)/../build-uno
ARDUINO_LIBS  =
# This Arduino core needs these flags (docs/design.md section 4).
CXXFLAGS_STD  = -std=gnu++11 -fpermissive -DDECIMAL_DIG=17

include $(ARDMK_DIR)/Arduino.mk
