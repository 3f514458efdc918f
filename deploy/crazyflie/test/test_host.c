/* Host unit tests of the app's pure-C parts, with the exported policy:
 *
 *   test_host TEST_VECTORS_CSV
 *
 * 1. cppo_build_observation rebuilds, from each test vector's drone state (position,
 *    quaternion, world velocity, body rates given in deg/s as the gyro reports them) and goal,
 *    the observation cppo's simulator produced, within OBS_TOL;
 *    the policy on the rebuilt observation gives the Rust action within ACT_TOL.
 * 2. cppo_obstacle_query on known points of a sphere, a box and a cylinder; the disturbance
 *    observer's bookkeeping (with CPPO_OBS_DISTURBANCE).
 * 3. cppo_rpm_to_pwm / cppo_pwm_to_rpm: the curve's known values, clamping, NaN.
 * 4. The harness: self test gate, arming, warm-up, dead-man switch, fallback, rate.
 * Prints a summary line; exit 1 on any failure. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cppo_adapter.h"
#include "cppo_harness.h"
#include "cppo_motors.h"
#include "cppo_policy.h"
#include "cppo_scenario.h"

#define OBS_TOL 1e-5 /* |rebuilt - simulator| <= OBS_TOL * (1 + |simulator|) */
#define ACT_TOL 1e-4 /* |policy(rebuilt) - Rust action| <= ACT_TOL */
#define STATE_COLUMNS 16
#if CPPO_OBS_DISTURBANCE >= 0
#define OBSERVER_COLUMNS 7 /* prev_disturbance (3), prev_vel (3), prev_thrust */
#else
#define OBSERVER_COLUMNS 0
#endif
#define COLUMNS (2 + CPPO_OBS_DIM + 2 * CPPO_ACT_DIM + STATE_COLUMNS + OBSERVER_COLUMNS)

static int failures = 0;

#define CHECK(cond, ...)                                                                           \
    do {                                                                                           \
        if (!(cond)) {                                                                             \
            ++failures;                                                                            \
            fprintf(stderr, "FAILED %s:%d: ", __FILE__, __LINE__);                                 \
            fprintf(stderr, __VA_ARGS__);                                                          \
            fprintf(stderr, "\n");                                                                 \
        }                                                                                          \
    } while (0)

static int near(double a, double b, double tol) { return fabs(a - b) <= tol; }

static void test_vectors(const char *path, long *rows_out, double *obs_err, double *act_err)
{
    static char line[1 << 16];
    static const cppo_obstacle_t obstacles[] = CPPO_APP_OBSTACLES;
    FILE *f = fopen(path, "r");
    long rows = 0;
    *obs_err = 0.0;
    *act_err = 0.0;
    CHECK(f != NULL && fgets(line, sizeof line, f) != NULL, "cannot read %s", path);
    if (f == NULL) {
        return;
    }
    while (fgets(line, sizeof line, f) != NULL) {
        double v[COLUMNS];
        const double *st;
        float obs[CPPO_OBS_DIM], act[CPPO_ACT_DIM], goal[3];
        cppo_state_t s;
        cppo_history_t hist;
        char *p = line;
        int k;
        for (k = 0; k < COLUMNS; ++k) {
            v[k] = strtod(p, &p);
            if (*p == ',') {
                ++p;
            }
        }
        st = v + 2 + CPPO_OBS_DIM + 2 * CPPO_ACT_DIM;
        for (k = 0; k < 3; ++k) {
            s.pos[k] = (float)st[k];
            s.vel[k] = (float)st[7 + k];
            s.gyro_dps[k] = (float)(st[10 + k] * (180.0 / 3.14159265358979323846));
            goal[k] = (float)st[13 + k];
        }
        for (k = 0; k < 4; ++k) {
            s.quat[k] = (float)st[3 + k];
        }
        cppo_history_reset(&hist);
#if CPPO_OBS_LAST_ACTION_COUNT > 0
        for (k = 0; k < CPPO_HISTORY_LEN; ++k) {
            hist.actions[k] = (float)v[2 + CPPO_OBS_LAST_ACTIONS + k];
        }
#endif
#if CPPO_OBS_DISTURBANCE >= 0
        /* The observer's state before this step, from the simulator; then one update. At an
         * episode's first step there is no previous state: the update only notes the velocity. */
        if (v[1] > 0.0) {
            const double *ob = st + STATE_COLUMNS;
            for (k = 0; k < 3; ++k) {
                hist.disturbance[k] = (float)ob[k];
                hist.last_vel[k] = (float)ob[3 + k];
            }
            hist.thrust = (float)ob[6];
            hist.observed = 1;
        }
        cppo_history_observe(&hist, &s);
#endif
        cppo_build_observation(&s, goal, obstacles, (int)(sizeof obstacles / sizeof obstacles[0]),
                               &hist, obs);
        for (k = 0; k < CPPO_OBS_DIM; ++k) {
            double want = v[2 + k], e = fabs(obs[k] - want) / (1.0 + fabs(want));
            if (!(e <= *obs_err)) {
                *obs_err = e;
            }
            CHECK(e <= OBS_TOL, "row %ld: obs[%d] (%s) = %.9g, simulator %.9g", rows, k,
                  cppo_obs_names[k], obs[k], want);
        }
        cppo_policy_mean_action(obs, act);
        for (k = 0; k < CPPO_ACT_DIM; ++k) {
            double e = fabs(act[k] - v[2 + CPPO_OBS_DIM + k]);
            if (!(e <= *act_err)) {
                *act_err = e;
            }
            CHECK(e <= ACT_TOL, "row %ld: action %d = %.9g, Rust %.9g", rows, k, act[k],
                  v[2 + CPPO_OBS_DIM + k]);
        }
        ++rows;
    }
    fclose(f);
    *rows_out = rows;
}

/* The observer's bookkeeping: the first observe after a reset only notes the velocity; a
 * push notes the nominal thrust of the action; one step of free fall at the hover command
 * leaves the whole commanded acceleration thrust/m unexplained (along body z, downwards). */
static void test_observer(void)
{
#if CPPO_OBS_DISTURBANCE >= 0
    cppo_history_t h;
    cppo_state_t s;
    const float zero[CPPO_ACT_DIM] = {0.0f, 0.0f, 0.0f, 0.0f};
    float rpm[CPPO_ACT_DIM], want = 0.0f;
    int k;
    memset(&s, 0, sizeof s);
    s.quat[3] = 1.0f;
    cppo_history_reset(&h);
    cppo_history_push(&h, zero);
    cppo_policy_action_to_rpm(zero, rpm);
    for (k = 0; k < CPPO_ACT_DIM; ++k) {
        want += CPPO_NOMINAL_KF * rpm[k] * rpm[k];
    }
    CHECK(near(h.thrust, want, 1e-6 * want), "thrust %g vs %g", h.thrust, want);
    s.vel[2] = 1.0f;
    cppo_history_observe(&h, &s);
    CHECK(h.observed == 1 && h.disturbance[2] == 0.0f && h.last_vel[2] == 1.0f, "first observe");
    /* One step of free fall: dv = -g / ctrl_hz, expected thrust/m - g: unexplained -thrust/m. */
    s.vel[2] = 1.0f - CPPO_GRAVITY / (float)CPPO_CTRL_HZ;
    cppo_history_observe(&h, &s);
    CHECK(near(h.disturbance[2], -CPPO_DISTURBANCE_ALPHA * want / CPPO_NOMINAL_MASS, 1e-4),
          "free fall %g", h.disturbance[2]);
    CHECK(h.disturbance[0] == 0.0f && h.disturbance[1] == 0.0f, "free fall x y");
#endif
}

static void test_geometry(void)
{
    cppo_obstacle_t sphere = {CPPO_OBSTACLE_SPHERE, {1.0f, 0.0f, 1.0f}, {0.2f, 0.0f, 0.0f}};
    cppo_obstacle_t box = {CPPO_OBSTACLE_BOX, {0.0f, 0.0f, 1.0f}, {0.5f, 0.25f, 1.0f}};
    cppo_obstacle_t cyl = {CPPO_OBSTACLE_CYLINDER, {2.0f, 0.0f, 0.0f}, {0.3f, 1.5f, 0.0f}};
    float p[3], v[3], d;
    p[0] = 0.0f; p[1] = 0.0f; p[2] = 1.0f;
    d = cppo_obstacle_query(&sphere, p, v);
    CHECK(near(d, 0.8, 1e-6) && near(v[0], 0.8, 1e-6) && near(v[1], 0, 1e-7), "sphere %g", d);
    p[0] = 0.0f; p[1] = 1.0f; p[2] = 1.0f; /* outside the box, facing its +y face */
    d = cppo_obstacle_query(&box, p, v);
    CHECK(near(d, 0.75, 1e-6) && near(v[1], -0.75, 1e-6), "box outside %g", d);
    p[0] = 0.4f; p[1] = 0.0f; p[2] = 1.0f; /* inside, 0.1 from the +x face */
    d = cppo_obstacle_query(&box, p, v);
    CHECK(near(d, -0.1, 1e-6) && near(v[0], 0.1, 1e-6), "box inside %g", d);
    p[0] = 2.0f; p[1] = 1.0f; p[2] = 1.0f; /* beside the cylinder */
    d = cppo_obstacle_query(&cyl, p, v);
    CHECK(near(d, 0.7, 1e-6) && near(v[1], -0.7, 1e-6) && near(v[2], 0, 1e-7), "cyl side %g", d);
    p[0] = 2.0f; p[1] = 0.1f; p[2] = 2.0f; /* above its top face */
    d = cppo_obstacle_query(&cyl, p, v);
    CHECK(near(d, 0.5, 1e-6) && near(v[2], -0.5, 1e-6), "cyl top %g", d);
}

static void test_euler_and_frames(void)
{
    /* 90 degrees of yaw: q = (0, 0, sin 45, cos 45). */
    float q[4] = {0.0f, 0.0f, 0.70710678f, 0.70710678f}, rpy[3], v[3] = {1.0f, 0.0f, 0.0f}, w[3];
    cppo_quat_to_rpy(q, rpy);
    CHECK(near(rpy[0], 0, 1e-6) && near(rpy[1], 0, 1e-6) && near(rpy[2], 1.5707963, 1e-6),
          "rpy %g %g %g", rpy[0], rpy[1], rpy[2]);
    cppo_body_to_world(q, v, w); /* body x points along world y */
    CHECK(near(w[0], 0, 1e-6) && near(w[1], 1, 1e-6) && near(w[2], 0, 1e-6), "R v = %g %g %g", w[0],
          w[1], w[2]);
}

static void test_motors(void)
{
    CHECK(cppo_rpm_to_pwm(14468.43f) == 38727, "hover pwm %u", cppo_rpm_to_pwm(14468.43f));
    CHECK(cppo_rpm_to_pwm(0.0f) == 20000, "low clamp");
    CHECK(cppo_rpm_to_pwm(1e6f) == 65535, "high clamp");
    CHECK(cppo_rpm_to_pwm(0.0f / 0.0f) == 20000, "NaN");
    CHECK(near(cppo_pwm_to_rpm(cppo_rpm_to_pwm(15000.0f)), 15000.0, 0.2685), "round trip");
    CHECK(cppo_rpm_to_pwm(CPPO_RPM_OFFSET + CPPO_RPM_GAIN) > cppo_rpm_to_pwm(CPPO_RPM_OFFSET),
          "monotone over the policy's range");
}

static void test_harness(void)
{
    cppo_harness_t h;
    int due = 0, t;
    cppo_harness_init(&h, 3); /* self test failed */
    cppo_harness_heartbeat(&h, 0);
    CHECK(cppo_harness_request(&h, 0, 1) == CPPO_DISARMED, "armed despite a failed self test");

    cppo_harness_init(&h, 0);
    CHECK(cppo_harness_request(&h, 0, 1) == CPPO_DISARMED, "armed without a heartbeat");
    cppo_harness_heartbeat(&h, 10);
    CHECK(cppo_harness_request(&h, 10, 1) == CPPO_WARMUP, "no warm-up");
    CHECK(cppo_harness_update(&h, 10 + CPPO_WARMUP_MS - 1, 1, 0.0f) == CPPO_FALLBACK,
          "warm-up outlived the dead-man switch"); /* 499 ms without heartbeat > 200 ms */

    cppo_harness_init(&h, 0);
    cppo_harness_heartbeat(&h, 1000);
    cppo_harness_request(&h, 1000, 1);
    for (t = 1000; t <= 1000 + (int)CPPO_WARMUP_MS; t += 100) {
        cppo_harness_heartbeat(&h, (uint32_t)t);
        cppo_harness_update(&h, (uint32_t)t, 1, 0.1f);
    }
    CHECK(h.mode == CPPO_FLYING, "not flying after warm-up: %d", h.mode);
    CHECK(cppo_harness_update(&h, 1500 + CPPO_DEADMAN_MS, 1, 0.1f) == CPPO_FLYING, "early cut");
    CHECK(cppo_harness_update(&h, 1501 + CPPO_DEADMAN_MS, 1, 0.1f) == CPPO_FALLBACK,
          "dead-man switch did not trip");
    CHECK(cppo_harness_request(&h, 2000, 1) == CPPO_FALLBACK, "re-armed without disarming");
    CHECK(cppo_harness_request(&h, 2000, 0) == CPPO_DISARMED, "disarm");

    cppo_harness_init(&h, 0);
    cppo_harness_heartbeat(&h, 0);
    cppo_harness_request(&h, 0, 1);
    CHECK(cppo_harness_update(&h, 1, 0, 0.0f) == CPPO_FALLBACK, "NaN did not stop the policy");
    cppo_harness_init(&h, 0);
    cppo_harness_heartbeat(&h, 0);
    cppo_harness_request(&h, 0, 1);
    CHECK(cppo_harness_update(&h, 1, 1, CPPO_MAX_TILT + 0.01f) == CPPO_FALLBACK, "tilt");

    /* Tick wrap-around: a heartbeat just before 2^32 is still fresh just after it. */
    cppo_harness_init(&h, 0);
    cppo_harness_heartbeat(&h, 0xFFFFFFF0u);
    CHECK(cppo_harness_request(&h, 0x10u, 1) == CPPO_WARMUP, "wrap");

    for (t = 0; t < 1000; ++t) {
        due += cppo_harness_policy_due(&h, CPPO_CTRL_HZ);
    }
    CHECK(due == CPPO_CTRL_HZ, "policy ran %d times in 1000 ticks, want %d", due, CPPO_CTRL_HZ);
}

int main(int argc, char **argv)
{
    long rows = 0;
    double obs_err = 0.0, act_err = 0.0;
    if (argc != 2) {
        fprintf(stderr, "usage: %s test_vectors.csv\n", argv[0]);
        return 2;
    }
    CHECK(cppo_policy_self_test() == 0, "self test %d", cppo_policy_self_test());
    test_vectors(argv[1], &rows, &obs_err, &act_err);
    CHECK(rows >= 100, "only %ld test vectors", rows);
    test_geometry();
    test_observer();
    test_euler_and_frames();
    test_motors();
    test_harness();
    printf("deploy host tests: %s; %ld states rebuilt, obs max rel err %.2e, action max abs err "
           "%.2e\n",
           failures == 0 ? "ok" : "FAILED", rows, obs_err, act_err);
    return failures == 0 ? 0 : 1;
}
