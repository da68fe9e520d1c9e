# Builds the simavr harness (host program) against Debian's libsimavr.
#   make            -> ./twsbr_sim
# Needs: libsimavr-dev, libelf-dev, pkg-config (see firmware/setup_toolchain.sh).
CC ?= cc
PKG_CONFIG ?= pkg-config
SIMAVR_CFLAGS := $(shell $(PKG_CONFIG) --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS := $(shell $(PKG_CONFIG) --libs simavr 2>/dev/null || echo -lsimavr) -lelf
CFLAGS ?= -O2 -g -Wall -Wextra -Wno-unused-parameter
OUT ?= twsbr_sim

$(OUT): twsbr_sim.c
	$(CC) $(CFLAGS) $(SIMAVR_CFLAGS) -o $@ $< $(SIMAVR_LIBS)

clean:
	rm -f $(OUT)

.PHONY: clean
