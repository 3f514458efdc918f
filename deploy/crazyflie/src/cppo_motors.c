/* cppo_motors.c -- see cppo_motors.h. */
#include "cppo_motors.h"

uint16_t cppo_rpm_to_pwm(float rpm)
{
    float pwm = (rpm - CPPO_PWM2RPM_CONST) / CPPO_PWM2RPM_SCALE;
    if (!(pwm >= CPPO_MIN_PWM)) { /* also NaN */
        pwm = CPPO_MIN_PWM;
    }
    if (pwm > CPPO_MAX_PWM) {
        pwm = CPPO_MAX_PWM;
    }
    return (uint16_t)(pwm + 0.5f);
}

float cppo_pwm_to_rpm(uint16_t pwm) { return CPPO_PWM2RPM_SCALE * (float)pwm + CPPO_PWM2RPM_CONST; }
