# srv02.mk: include from your Makefile, e.g.
#   SRV02_DIR := path/to/this/folder
#   include $(SRV02_DIR)/srv02.mk
#   SRCS += $(SRV02_SRC)
#   CFLAGS += $(SRV02_CFLAGS) -I$(SRV02_INC)
SRV02_DIR ?= $(dir $(lastword $(MAKEFILE_LIST)))
# the folder with or without a trailing slash
SRV02_SRC := $(SRV02_DIR:%/=%)/srv02.c $(SRV02_DIR:%/=%)/srv02_ref.c
SRV02_INC := $(SRV02_DIR:%/=%)
SRV02_CFLAGS := -std=c99 -ffp-contract=off -Wall -Wextra -pedantic -Wdouble-promotion -Wconversion -Wshadow
# -ffp-contract=off: no fused multiply-add, the float semantics the library was verified with
# Cortex-M4F: -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -Os
