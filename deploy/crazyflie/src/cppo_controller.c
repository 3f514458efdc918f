/* cppo_controller.c -- the Crazyflie out-of-tree controller that flies a cppo policy.
 *
 * Firmware glue only (needs crazyflie-firmware's headers; NOT compiled in cppo's CI and NOT
 * tried on hardware). Everything that computes something lives in the host-tested files:
 * cppo_adapter.c (observation), cppo_motors.c (RPM -> PWM), cppo_harness.c (arming,
 * dead-man switch, fallback, rate) and the exported cppo_policy.c.
 *
 * Select it with CONFIG_CONTROLLER_OOT=y (app-config) and the parameter stabilizer.controller
 * = 5 (ControllerTypeOot). Parameters (group "cppo"): arm (1 arms, 0 disarms; every write is a
 * heartbeat), beat (write regularly, at least every CPPO_DEADMAN_MS, to keep flying).
 * Logs (group "cppo"): mode, selftest, and the four PWM commands. */
#include <math.h>
#include <stdbool.h>
#include <stdint.h>

#include "app.h"
#include "FreeRTOS.h"
#include "task.h"
#define DEBUG_MODULE "CPPO"
#include "debug.h"
#include "controller.h"
#include "controller_pid.h"
#include "log.h"
#include "motors.h"
#include "param.h"

#include "cppo_adapter.h"
#include "cppo_harness.h"
#include "cppo_motors.h"
#include "cppo_policy.h"
#include "cppo_scenario.h"

static cppo_harness_t harness;
static cppo_history_t history;
static int self_test_result = -1;
static uint8_t arm_param = 0, arm_seen = 0;
static uint8_t beat_param = 0, beat_seen = 0;
static uint8_t mode_log = CPPO_DISARMED;
static uint16_t pwm[CPPO_ACT_DIM];
static const cppo_obstacle_t obstacles[] = CPPO_APP_OBSTACLES;
static const float goal[3] = CPPO_APP_GOAL;

void appMain(void)
{
    DEBUG_PRINT("cppo policy %s (config %s)\n", CPPO_CHECKPOINT, CPPO_CONFIG_HASH);
    while (1) {
        vTaskDelay(M2T(2000));
    }
}

void controllerOutOfTreeInit(void)
{
    self_test_result = cppo_policy_self_test();
    cppo_harness_init(&harness, self_test_result);
    cppo_history_reset(&history);
    controllerPidInit();
    DEBUG_PRINT("self test %s (%d)\n", self_test_result == 0 ? "passed" : "FAILED", self_test_result);
}

bool controllerOutOfTreeTest(void)
{
    /* A policy that does not reproduce its own test vectors must not fly. */
    return cppo_policy_self_test() == 0;
}

void controllerOutOfTree(control_t *control, const setpoint_t *setpoint,
                         const sensorData_t *sensors, const state_t *state, const uint32_t tick)
{
    uint32_t now_ms = T2M(xTaskGetTickCount());
    cppo_state_t s;
    float obs[CPPO_OBS_DIM], action[CPPO_ACT_DIM], rpm[CPPO_ACT_DIM];
    int j, finite = 1;
    cppo_mode_t mode;

    if (beat_param != beat_seen) {
        beat_seen = beat_param;
        cppo_harness_heartbeat(&harness, now_ms);
    }
    if (arm_param != arm_seen) {
        arm_seen = arm_param;
        cppo_harness_heartbeat(&harness, now_ms);
        if (cppo_harness_request(&harness, now_ms, arm_param != 0) == CPPO_WARMUP) {
            cppo_history_reset(&history);
            for (j = 0; j < CPPO_ACT_DIM; ++j) {
                pwm[j] = (uint16_t)CPPO_WARMUP_PWM; /* until the first policy step */
            }
        }
    }

    s.pos[0] = state->position.x;
    s.pos[1] = state->position.y;
    s.pos[2] = state->position.z;
    /* quaternion_t is a union {q0..q3} = {x, y, z, w}: read it by field name. */
    s.quat[0] = state->attitudeQuaternion.x;
    s.quat[1] = state->attitudeQuaternion.y;
    s.quat[2] = state->attitudeQuaternion.z;
    s.quat[3] = state->attitudeQuaternion.w;
    s.vel[0] = state->velocity.x;
    s.vel[1] = state->velocity.y;
    s.vel[2] = state->velocity.z;
    s.gyro_dps[0] = sensors->gyro.x;
    s.gyro_dps[1] = sensors->gyro.y;
    s.gyro_dps[2] = sensors->gyro.z;

    if (cppo_harness_policy_due(&harness, CPPO_CTRL_HZ) && harness.mode == CPPO_FLYING) {
        cppo_history_observe(&history, &s);
        cppo_build_observation(&s, goal, obstacles, (int)(sizeof obstacles / sizeof obstacles[0]),
                               &history, obs);
        for (j = 0; j < CPPO_OBS_DIM; ++j) {
            finite &= isfinite(obs[j]) != 0;
        }
        cppo_policy_mean_action(obs, action);
        for (j = 0; j < CPPO_ACT_DIM; ++j) {
            finite &= isfinite(action[j]) != 0;
        }
        cppo_history_push(&history, action);
        cppo_policy_action_to_rpm(action, rpm);
        for (j = 0; j < CPPO_ACT_DIM; ++j) {
            pwm[j] = cppo_rpm_to_pwm(rpm[j]); /* held until the next policy step */
        }
    }
    {
        float rpy[3];
        cppo_quat_to_rpy(s.quat, rpy);
        mode = cppo_harness_update(&harness, now_ms, finite,
                                   fabsf(rpy[0]) > fabsf(rpy[1]) ? fabsf(rpy[0]) : fabsf(rpy[1]));
    }
    mode_log = (uint8_t)mode;

    if (mode == CPPO_WARMUP || mode == CPPO_FLYING) {
        /* Rotors 0..3 -> M1..M4, as gym-pybullet-drones' DSLPIDControl mixer has it: unverified
         * on hardware, check with the propellers off. */
        for (j = 0; j < CPPO_ACT_DIM; ++j) {
            uint16_t cmd = mode == CPPO_WARMUP ? (uint16_t)CPPO_WARMUP_PWM : pwm[j];
            motorsSetRatio((uint32_t)j, cmd);
        }
        /* Keep the stabilizer's own power distribution out of the way. */
        control->thrust = 0.0f;
        control->roll = 0;
        control->pitch = 0;
        control->yaw = 0;
    } else {
        controllerPid(control, setpoint, sensors, state, tick);
    }
}

PARAM_GROUP_START(cppo)
PARAM_ADD(PARAM_UINT8, arm, &arm_param)
PARAM_ADD(PARAM_UINT8, beat, &beat_param)
PARAM_GROUP_STOP(cppo)

LOG_GROUP_START(cppo)
LOG_ADD(LOG_UINT8, mode, &mode_log)
LOG_ADD(LOG_INT32, selftest, &self_test_result)
LOG_ADD(LOG_UINT16, m1, &pwm[0])
LOG_ADD(LOG_UINT16, m2, &pwm[1])
LOG_ADD(LOG_UINT16, m3, &pwm[2])
LOG_ADD(LOG_UINT16, m4, &pwm[3])
LOG_GROUP_STOP(cppo)
