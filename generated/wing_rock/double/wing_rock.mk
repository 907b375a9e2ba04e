# wing_rock.mk: include from your Makefile, e.g.
#   WING_ROCK_DIR := path/to/this/folder
#   include $(WING_ROCK_DIR)/wing_rock.mk
#   SRCS += $(WING_ROCK_SRC)
#   CFLAGS += $(WING_ROCK_CFLAGS) -I$(WING_ROCK_INC)
WING_ROCK_DIR ?= $(dir $(lastword $(MAKEFILE_LIST)))
# the folder with or without a trailing slash
WING_ROCK_SRC := $(WING_ROCK_DIR:%/=%)/wing_rock.c $(WING_ROCK_DIR:%/=%)/wing_rock_ref.c
WING_ROCK_INC := $(WING_ROCK_DIR:%/=%)
WING_ROCK_CFLAGS := -std=c99 -ffp-contract=off -Wall -Wextra -pedantic -Wdouble-promotion -Wconversion -Wshadow
# -ffp-contract=off: no fused multiply-add, the float semantics the library was verified with
# Cortex-M4F: -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -Os
