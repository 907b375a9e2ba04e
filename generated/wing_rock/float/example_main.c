/*
 * example_main.c: calling the wing_rock controller from a timer interrupt.
 *
 * Configure a timer to interrupt every WING_ROCK_DT seconds (0.001 s);
 * read the sensors into meas[], fill ref[], call wing_rock_step() and write u[] to
 * the actuators. The board-specific parts are the three stubs below.
 */
#include <stddef.h>

#include "wing_rock.h"

static wing_rock_state controller;                  /* all controller memory */
static wing_rock_real meas[WING_ROCK_NMEAS];
static wing_rock_real ref[WING_ROCK_NREF];
static wing_rock_real u[WING_ROCK_NU];

static void read_sensors(wing_rock_real m[]) { int i; for (i = 0; i < WING_ROCK_NMEAS; ++i) m[i] = 0; }
static void read_reference(wing_rock_real r[]) { int i; for (i = 0; i < WING_ROCK_NREF; ++i) r[i] = 0; }
static void write_actuators(const wing_rock_real v[]) { (void)v; }

/* Timer interrupt at the design's sample time. */
void controller_tick(void);
void controller_tick(void)
{
    read_sensors(meas);
    read_reference(ref);
    (void)wing_rock_step(&controller, meas, ref, u, NULL);  /* on a fault u is the held control */
    write_actuators(u);
}

int main(void)
{
    read_sensors(meas);
    if (wing_rock_init(&controller, meas) != WING_ROCK_OK) {
        return 1;                                  /* sensors not ready */
    }
    /* start the timer here; in this sketch the ticks are called directly */
    for (;;) {
        controller_tick();
    }
}
