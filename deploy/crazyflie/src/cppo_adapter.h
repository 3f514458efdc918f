/* cppo_adapter.h -- the flight controller's state estimate -> cppo's observation.
 *
 * Pure C99 (uses <math.h>), no firmware headers: compiled and unit-tested on the host
 * (test/test_host.c) as well as in the firmware.
 *
 * Conversions (cppo trains on gym-pybullet-drones' observation, see cppo_policy.h):
 *   - quaternion (x, y, z, w; body -> world) -> roll, pitch, yaw with PyBullet's
 *     getEulerFromQuaternion formula (the one cppo's simulator uses);
 *   - gyro, deg/s in the body frame -> rad/s in the world frame (PyBullet's getBaseVelocity
 *     reports the world-frame angular velocity, so the policy was trained on that);
 *   - goal - position, world frame;
 *   - for the CPPO_OBS_OBSTACLE_SLOTS nearest obstacles (nearest first, ties by table order):
 *     vector to the nearest surface point, signed distance, size, present flag; zeros for
 *     empty slots;
 *   - the last CPPO_OBS_LAST_ACTION_COUNT clipped actions, oldest first;
 *   - if CPPO_OBS_DISTURBANCE >= 0, the disturbance observer's estimate: call
 *     cppo_history_observe once per control step with the new state, before building the
 *     observation (the velocity's change times CPPO_CTRL_HZ minus the nominal airframe's
 *     acceleration at the last pushed action, low-passed with CPPO_DISTURBANCE_ALPHA).
 *   - if CPPO_OBS_ACTION_DELAY >= 0, the control loop's delay in control steps,
 *     CPPO_ACTION_DELAY_STEPS (0 unless defined before cppo_policy.h: a policy on the MCU);
 * Frames: the world frame must be the one the layout is given in (x, y, z up, m), and the
 * firmware's body frame (x forward, y left, z up) is taken as the simulator's CF2X body frame. */
#ifndef CPPO_ADAPTER_H
#define CPPO_ADAPTER_H

#include "cppo_policy.h"

/* What the firmware's estimator and IMU give. */
typedef struct {
    float pos[3];      /* m, world */
    float quat[4];     /* x, y, z, w; body -> world */
    float vel[3];      /* m/s, world */
    float gyro_dps[3]; /* deg/s, body frame (sensors->gyro) */
} cppo_state_t;

#if CPPO_OBS_LAST_ACTION_COUNT > 0
#define CPPO_HISTORY_LEN (CPPO_OBS_LAST_ACTION_COUNT * CPPO_ACT_DIM)
#else
#define CPPO_HISTORY_LEN 1
#endif

/* Past actions, oldest first, and the disturbance observer's state; cleared by
 * cppo_history_reset. */
typedef struct {
    float actions[CPPO_HISTORY_LEN];
    float disturbance[3]; /* m/s^2, world: the estimate (CPPO_OBS_DISTURBANCE) */
    float last_vel[3];    /* m/s, world: the velocity of the last observed state */
    float thrust;         /* N: the nominal thrust of the last pushed action */
    int observed;         /* 0 until the first cppo_history_observe after a reset */
} cppo_history_t;

/* Signed distance from p to the obstacle surface and the vector to its nearest point. */
float cppo_obstacle_query(const cppo_obstacle_t *o, const float p[3], float to_surface[3]);

/* PyBullet's getEulerFromQuaternion of q = (x, y, z, w). */
void cppo_quat_to_rpy(const float q[4], float rpy[3]);

/* v_world = R(q) v_body with Bullet's rotation matrix of q = (x, y, z, w). */
void cppo_body_to_world(const float q[4], const float v_body[3], float v_world[3]);

void cppo_history_reset(cppo_history_t *h);
/* Appends the clipped action (the oldest drops out) and notes its nominal thrust. */
void cppo_history_push(cppo_history_t *h, const float action[CPPO_ACT_DIM]);
/* One step of the disturbance observer with the new state (no-op without
 * CPPO_OBS_DISTURBANCE): the first call after a reset only notes the velocity. */
void cppo_history_observe(cppo_history_t *h, const cppo_state_t *s);

/* The observation of state s for a goal and an obstacle table. */
void cppo_build_observation(const cppo_state_t *s, const float goal[3],
                            const cppo_obstacle_t *obstacles, int n_obstacles,
                            const cppo_history_t *history, float obs[CPPO_OBS_DIM]);

#endif /* CPPO_ADAPTER_H */
