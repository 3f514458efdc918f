/* cppo_harness.c -- see cppo_harness.h. */
#include "cppo_harness.h"

static void enter(cppo_harness_t *h, cppo_mode_t m, uint32_t now_ms)
{
    h->mode = m;
    h->mode_since_ms = now_ms;
}

void cppo_harness_init(cppo_harness_t *h, int self_test_result)
{
    h->mode = CPPO_DISARMED;
    h->self_test_passed = self_test_result == 0;
    h->mode_since_ms = 0;
    h->last_heartbeat_ms = 0;
    h->have_heartbeat = 0;
    h->rate_acc = 0;
}

void cppo_harness_heartbeat(cppo_harness_t *h, uint32_t now_ms)
{
    h->last_heartbeat_ms = now_ms;
    h->have_heartbeat = 1;
}

static int heartbeat_fresh(const cppo_harness_t *h, uint32_t now_ms)
{
    /* Unsigned difference: correct across the 32-bit tick wrap. */
    return h->have_heartbeat && (uint32_t)(now_ms - h->last_heartbeat_ms) <= CPPO_DEADMAN_MS;
}

cppo_mode_t cppo_harness_request(cppo_harness_t *h, uint32_t now_ms, int arm)
{
    if (!arm) {
        if (h->mode == CPPO_FALLBACK || h->mode == CPPO_DISARMED) {
            enter(h, CPPO_DISARMED, now_ms);
        } else {
            enter(h, CPPO_FALLBACK, now_ms);
        }
    } else if (h->mode == CPPO_DISARMED && h->self_test_passed && heartbeat_fresh(h, now_ms)) {
        enter(h, CPPO_WARMUP, now_ms);
        h->rate_acc = 0;
    }
    return h->mode;
}

cppo_mode_t cppo_harness_update(cppo_harness_t *h, uint32_t now_ms, int finite, float tilt)
{
    if (h->mode == CPPO_WARMUP || h->mode == CPPO_FLYING) {
        if (!heartbeat_fresh(h, now_ms) || !finite || !(tilt <= CPPO_MAX_TILT)) {
            enter(h, CPPO_FALLBACK, now_ms);
        } else if (h->mode == CPPO_WARMUP &&
                   (uint32_t)(now_ms - h->mode_since_ms) >= CPPO_WARMUP_MS) {
            enter(h, CPPO_FLYING, now_ms);
        }
    }
    return h->mode;
}

int cppo_harness_policy_due(cppo_harness_t *h, uint32_t ctrl_hz)
{
    h->rate_acc += ctrl_hz;
    if (h->rate_acc >= 1000u) {
        h->rate_acc -= 1000u;
        return 1;
    }
    return 0;
}
