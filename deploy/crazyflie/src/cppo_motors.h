/* cppo_motors.h -- rotor RPM -> Crazyflie motor command (16-bit PWM ratio).
 *
 * The CF2.x curve identified by UTIAS DSL and used by gym-pybullet-drones' DSLPIDControl
 * (gym_pybullet_drones/control/DSLPIDControl.py: PWM2RPM_SCALE = 0.2685,
 * PWM2RPM_CONST = 4070.3, MIN_PWM = 20000, MAX_PWM = 65535):
 *
 *     RPM = 0.2685 * PWM + 4070.3      =>   PWM = (RPM - 4070.3) / 0.2685
 *
 * with PWM the ratio passed to the firmware's motorsSetRatio (0..65535). The curve was
 * identified at one battery voltage; there is no battery compensation here (RLtools'
 * learning-to-fly controller has none either). cppo's hover RPM, 14468, maps to PWM 38727.
 * Pure C99, host-tested. Override the constants with -D to use another identification. */
#ifndef CPPO_MOTORS_H
#define CPPO_MOTORS_H

#include <stdint.h>

#ifndef CPPO_PWM2RPM_SCALE
#define CPPO_PWM2RPM_SCALE 0.2685f
#endif
#ifndef CPPO_PWM2RPM_CONST
#define CPPO_PWM2RPM_CONST 4070.3f
#endif
#ifndef CPPO_MIN_PWM
#define CPPO_MIN_PWM 20000.0f
#endif
#ifndef CPPO_MAX_PWM
#define CPPO_MAX_PWM 65535.0f
#endif

/* PWM ratio for a rotor speed, clamped to [CPPO_MIN_PWM, CPPO_MAX_PWM], rounded; NaN gives
 * CPPO_MIN_PWM. */
uint16_t cppo_rpm_to_pwm(float rpm);

/* The RPM a PWM ratio gives on the curve (for logs and tests). */
float cppo_pwm_to_rpm(uint16_t pwm);

#endif /* CPPO_MOTORS_H */
