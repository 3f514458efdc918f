# Out-of-tree Crazyflie app flying a cppo policy (see README.md).
#
#   cppo export --checkpoint CKPT --format c --out policy
#   make CRAZYFLIE_BASE=/path/to/crazyflie-firmware && make cload
#
# The firmware's Kbuild system builds the files listed in Kbuild and src/Kbuild with the
# configuration in app-config.
CRAZYFLIE_BASE ?= ../../../crazyflie-firmware

OOT_CONFIG := $(PWD)/app-config
EXTRA_CFLAGS += -I$(PWD)/src -I$(PWD)/policy

include $(CRAZYFLIE_BASE)/tools/make/oot.mk
