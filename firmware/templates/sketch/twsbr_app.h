/* twsbr_app.h -- everything the sketch does each tick that is not hardware
 * access: gyro-bias calibration, the fixed-point complementary filter,
 * wheel speed from the encoders, the safety state machine (fall cut-off,
 * sensor fault), the controller call, the excitation and the saturation.
 * Portable C, bit-exact with twsbr.firmware.twin (see docs/firmware.md). */
#ifndef TWSBR_APP_H
#define TWSBR_APP_H
#include <stdint.h>
#include "twsbr_excite.h"

#ifdef __cplusplus
extern "C" {
#endif

enum { TWSBR_S_CALIB = 0, TWSBR_S_RUN = 1, TWSBR_S_FALLEN = 2, TWSBR_S_FAULT = 3 };

#define TWSBR_F_STREAMING 0x01
#define TWSBR_F_EXCITING 0x02
#define TWSBR_F_FALLEN 0x04
#define TWSBR_F_MOTOR_CUT 0x08
#define TWSBR_F_SATURATED 0x10
#define TWSBR_F_I2C_ERROR 0x20
#define TWSBR_F_OVERRUN 0x40

enum {
	TWSBR_EV_FALL = 1,
	TWSBR_EV_MOTOR_CUTOFF = 2,
	TWSBR_EV_I2C_ERROR = 3,
	TWSBR_EV_WATCHDOG_RESET = 4,
	TWSBR_EV_SATURATION = 5,
	TWSBR_EV_UPRIGHT = 6,
	TWSBR_EV_OVERRUN = 7
};

typedef struct {
	int16_t acc[3], gyro[3]; /* raw MPU-6050 counts */
	int32_t enc_l, enc_r;    /* encoder counts, > 0 toward +x */
	uint8_t imu_ok;          /* 1 if the burst read returned 14 bytes */
	uint8_t imu_status;      /* Wire error code otherwise */
	uint8_t overrun;         /* the previous tick overran its period */
} twsbr_in_t;

#define TWSBR_MAX_EVENTS 4
typedef struct {
	int16_t pwm;          /* command applied to both motors, -255..255 */
	int16_t r;            /* excitation component applied */
	int16_t theta_tel;    /* tilt estimate [1e-4 rad] */
	int16_t theta, omega, speed, u; /* controller inputs and output (its units) */
	uint8_t flags;
	uint8_t motors_on;
	uint8_t n_events;
	uint8_t ev_code[TWSBR_MAX_EVENTS];
	int16_t ev_value[TWSBR_MAX_EVENTS];
} twsbr_out_t;

typedef struct {
	uint8_t state;
	uint8_t calibrated;
	uint8_t streaming;
	uint8_t saturated_prev;
	uint16_t count;   /* calibration samples / still ticks / good reads */
	int32_t gyro_sum;
	int32_t acc_sum[2]; /* calibration: sums of the tilt axes */
	int16_t bias;
	int32_t th;       /* tilt estimate [2^-24 rad] */
	int32_t enc_prev;
	twsbr_exc_t exc;
} twsbr_app_t;

void twsbr_app_init(twsbr_app_t *a);
void twsbr_app_step(twsbr_app_t *a, const twsbr_in_t *in, twsbr_out_t *o);
/* atan2(y, x) [2^-24 rad]: one division and a 129-entry table, exact integer arithmetic */
int32_t twsbr_atan2(int16_t y, int16_t x);

#ifdef __cplusplus
}
#endif
#endif
