/*
 * example_main.c: calling the srv02 controller from a timer interrupt.
 *
 * Configure a timer to interrupt every SRV02_DT seconds (0.001 s);
 * read the sensors into meas[], fill ref[], call srv02_step() and write u[] to
 * the actuators. The board-specific parts are the three stubs below.
 */
#include <stddef.h>

#include "srv02.h"

static srv02_state controller;                  /* all controller memory */
static srv02_real meas[SRV02_NMEAS];
static srv02_real ref[SRV02_NREF];
static srv02_real u[SRV02_NU];

static void read_sensors(srv02_real m[]) { int i; for (i = 0; i < SRV02_NMEAS; ++i) m[i] = 0; }
static void read_reference(srv02_real r[]) { int i; for (i = 0; i < SRV02_NREF; ++i) r[i] = 0; }
static void write_actuators(const srv02_real v[]) { (void)v; }

/* Timer interrupt at the design's sample time. */
void controller_tick(void);
void controller_tick(void)
{
    read_sensors(meas);
    read_reference(ref);
    (void)srv02_step(&controller, meas, ref, u, NULL);  /* on a fault u is the held control */
    write_actuators(u);
}

int main(void)
{
    read_sensors(meas);
    if (srv02_init(&controller, meas) != SRV02_OK) {
        return 1;                                  /* sensors not ready */
    }
    /* start the timer here; in this sketch the ticks are called directly */
    for (;;) {
        controller_tick();
    }
}
