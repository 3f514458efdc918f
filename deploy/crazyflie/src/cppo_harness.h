/* cppo_harness.h -- when the policy may drive the motors: self test, arming sequence,
 * motor warm-up, dead-man switch, fallback on bad numbers, and the policy rate.
 *
 * Pure C99 state machine, no firmware headers (host-tested in test/test_host.c). Times are
 * milliseconds of a monotonic clock (the firmware's tick at RATE_MAIN_LOOP = 1 kHz).
 *
 *   DISARMED --arm request, self test passed, heartbeat fresh--> WARMUP
 *   WARMUP   --CPPO_WARMUP_MS elapsed--> FLYING       (motors at CPPO_WARMUP_PWM meanwhile)
 *   WARMUP/FLYING --no heartbeat for CPPO_DEADMAN_MS, disarm request, non-finite
 *                   observation or action, tilt beyond CPPO_MAX_TILT--> FALLBACK
 *   FALLBACK --disarm request--> DISARMED
 *
 * In FALLBACK the firmware's own controller takes over again (the app hands control to the
 * PID controller and the commander's setpoint; the commander's watchdog then lands or
 * stops). The heartbeat is whatever the operator sends regularly (a parameter write or a
 * setpoint packet); losing it is the dead-man switch.
 * A failed self test keeps the harness DISARMED for good. */
#ifndef CPPO_HARNESS_H
#define CPPO_HARNESS_H

#include <stdint.h>

#ifndef CPPO_DEADMAN_MS
#define CPPO_DEADMAN_MS 200u /* RLtools' learning-to-fly controller: 200 ms packet timeout */
#endif
#ifndef CPPO_WARMUP_MS
#define CPPO_WARMUP_MS 500u /* motor warm-up before the policy flies (learning-to-fly: 500 ms) */
#endif
#ifndef CPPO_WARMUP_PWM
#define CPPO_WARMUP_PWM 20000u
#endif
#ifndef CPPO_MAX_TILT
#define CPPO_MAX_TILT 1.2f /* rad: cppo's termination.max_tilt default */
#endif

typedef enum {
    CPPO_DISARMED = 0,
    CPPO_WARMUP = 1,
    CPPO_FLYING = 2,
    CPPO_FALLBACK = 3
} cppo_mode_t;

typedef struct {
    cppo_mode_t mode;
    int self_test_passed;
    uint32_t mode_since_ms;
    uint32_t last_heartbeat_ms;
    int have_heartbeat;
    uint32_t rate_acc; /* policy-rate accumulator: CPPO_CTRL_HZ per 1000 ticks */
} cppo_harness_t;

/* self_test_result: what cppo_policy_self_test() returned (0 = passed). */
void cppo_harness_init(cppo_harness_t *h, int self_test_result);
void cppo_harness_heartbeat(cppo_harness_t *h, uint32_t now_ms);
/* arm = 1 requests arming, 0 requests disarming. Returns the new mode. */
cppo_mode_t cppo_harness_request(cppo_harness_t *h, uint32_t now_ms, int arm);
/* Once per main-loop tick, with the latest observation/action health:
 * finite = observation and action all finite, tilt = max(|roll|, |pitch|) in rad. */
cppo_mode_t cppo_harness_update(cppo_harness_t *h, uint32_t now_ms, int finite, float tilt);
/* 1 on the ticks where the policy runs: ctrl_hz times per 1000 calls, evenly spread
 * (zero-order hold in between). */
int cppo_harness_policy_due(cppo_harness_t *h, uint32_t ctrl_hz);

#endif /* CPPO_HARNESS_H */
