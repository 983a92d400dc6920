/* Yaw/pitch hobby servos on Timer1 OC1A/OC1B: 50 Hz fast PWM (mode 14, TOP = ICR1), 1..2 ms pulses for
 * -50..+50 degrees (per-servo calibration in EEPROM), slew-rate limited in the 1 ms tick. */
#ifndef SERES_SERVO_H
#define SERES_SERVO_H
#include <stdint.h>

enum { AXIS_YAW = 0, AXIS_PITCH = 1 };

typedef struct {
    int16_t min_us[2]; /* pulse width at -50.00 deg, microseconds, per axis */
    int16_t max_us[2]; /* pulse width at +50.00 deg */
} servo_cal_t;

void servo_init(const servo_cal_t *cal, int16_t yaw_cdeg, int16_t pitch_cdeg);
void servo_set_speed(uint16_t cdeg_per_s);
void servo_set_target(int16_t yaw_cdeg, int16_t pitch_cdeg);
uint8_t servo_moving(void);
/* The reported pose: the position the pulse now on the pins stands for (quantized to the 2 us timer step). */
int16_t servo_reported(uint8_t axis);

#endif
