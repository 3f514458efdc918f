/* A bare-metal Cortex-M4 image that only runs the exported policy: linked with -nostdlib
 * (test/m4.ld, STM32F405 memory map), it proves that the policy needs no library at all and
 * gives its flash and RAM footprint with arm-none-eabi-size. Built by scripts/test-c.sh. */
#include "cppo_policy.h"

typedef void (*cppo_handler_t)(void);
void cppo_reset_handler(void);

volatile int cppo_result;
volatile float cppo_action[CPPO_ACT_DIM];
static const float cppo_zero_obs[CPPO_OBS_DIM];

/* Initial stack pointer (top of the 128 KB SRAM) and reset vector. */
__attribute__((section(".isr_vector"), used)) const cppo_handler_t cppo_vectors[2] = {
    (cppo_handler_t)0x20020000u,
    cppo_reset_handler,
};

void cppo_reset_handler(void)
{
    float a[CPPO_ACT_DIM];
    int j;
    cppo_result = cppo_policy_self_test();
    cppo_policy_mean_action(cppo_zero_obs, a);
    for (j = 0; j < CPPO_ACT_DIM; ++j) {
        cppo_action[j] = a[j];
    }
    for (;;) {
    }
}
