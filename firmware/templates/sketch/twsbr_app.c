/* twsbr_app.c -- see twsbr_app.h and docs/firmware.md ("Sensor and safety arithmetic"). */
#include "twsbr_app.h"
#include "twsbr_config.h"
#include "twsbr_control.h"
#include "twsbr_pgm.h"

#define HALF_PI_U 26353589L  /* round(pi/2 * 2^24) */
#define PI_U 52707179L       /* round(pi * 2^24) */
#define TH_LIMIT_U 53687091L /* 3.2 rad: clamp of the estimate */

/* round(atan(i / 128) * 2^24), i = 0..128 */
static const int32_t atan_table[129] TWSBR_PROGMEM = {
#include "twsbr_atan_table.h"
};

static int32_t rd_atan(uint8_t i)
{
#ifdef __AVR__
	return (int32_t)pgm_read_dword(&atan_table[i]);
#else
	return atan_table[i];
#endif
}

/* atan(t / 2^15) [2^-24 rad] for t in [0, 2^15]: table and linear interpolation */
static int32_t atan_q15(int32_t t)
{
	uint8_t i = (uint8_t)(t >> 8), f = (uint8_t)(t & 255);
	int32_t lo = rd_atan(i);
	if (i >= 128) return lo;
	int32_t hi = rd_atan(i + 1);
	return lo + (((hi - lo) * f + 128) >> 8);
}

int32_t twsbr_atan2(int16_t y, int16_t x)
{
	if (x == 0 && y == 0) return 0;
	int32_t ax = x < 0 ? -(int32_t)x : x, ay = y < 0 ? -(int32_t)y : y, a;
	if (ay <= ax) a = atan_q15(((ay << 15) + ax / 2) / ax);
	else a = HALF_PI_U - atan_q15(((ax << 15) + ay / 2) / ay);
	if (x < 0) a = PI_U - a;
	return y < 0 ? -a : a;
}

static int16_t sat16(int32_t v) { return v > 32767 ? 32767 : v < -32768 ? -32768 : (int16_t)v; }

/* round(a / b) half away from zero, b > 0 */
static int32_t div_round(int32_t a, int32_t b) { return a >= 0 ? (a + b / 2) / b : -((-a + b / 2) / b); }

static int32_t tilt_acc(const int16_t *acc)
{
	return twsbr_atan2((int16_t)(TWSBR_TILT_NUM_SIGN * acc[TWSBR_TILT_NUM_AXIS]),
		(int16_t)(TWSBR_TILT_DEN_SIGN * acc[TWSBR_TILT_DEN_AXIS]));
}

static int16_t tel_theta(int32_t th) { return sat16(((th >> 8) * 10000L + 32768L) >> 16); }

static int32_t abs32(int32_t v) { return v < 0 ? -v : v; }

static void emit(twsbr_out_t *o, uint8_t code, int16_t value)
{
	if (o->n_events < TWSBR_MAX_EVENTS) {
		o->ev_code[o->n_events] = code;
		o->ev_value[o->n_events] = value;
		o->n_events++;
	}
}

void twsbr_app_init(twsbr_app_t *a)
{
	a->state = TWSBR_S_CALIB;
	a->calibrated = 0;
	a->streaming = 0;
	a->saturated_prev = 0;
	a->count = 0;
	a->gyro_sum = 0;
	a->acc_sum[0] = a->acc_sum[1] = 0;
	a->bias = 0;
	a->th = 0;
	a->enc_prev = 0;
	twsbr_exc_cfg_t cfg = {TWSBR_EXC_KIND, TWSBR_EXC_ORDER, TWSBR_EXC_HOLD, TWSBR_EXC_AMP, TWSBR_EXC_SEED,
		TWSBR_EXC_F_LO, TWSBR_EXC_F_HI, TWSBR_EXC_PERIOD};
	twsbr_exc_set(&a->exc, &cfg);
	twsbr_control_reset();
}

static void go_running(twsbr_app_t *a)
{
	a->state = TWSBR_S_RUN;
	a->count = 0;
	twsbr_control_reset();
}

void twsbr_app_step(twsbr_app_t *a, const twsbr_in_t *in, twsbr_out_t *o)
{
	int32_t enc = in->enc_l + in->enc_r;
	int32_t denc = enc - a->enc_prev;
	a->enc_prev = enc;
	uint8_t was_on = a->state == TWSBR_S_RUN;
	int16_t u = 0;
	o->n_events = 0;
	o->flags = a->streaming ? TWSBR_F_STREAMING : 0;
	if (in->overrun) {
		o->flags |= TWSBR_F_OVERRUN;
		emit(o, TWSBR_EV_OVERRUN, 0);
	}
	o->theta = o->omega = o->speed = o->u = 0;

	int32_t asum = abs32(in->acc[0]) + abs32(in->acc[1]) + abs32(in->acc[2]);
	if (!in->imu_ok || asum < TWSBR_ACC_MIN_SUM) {
		/* sensor failure: motors off until TWSBR_FAULT_OK_TICKS good reads */
		o->flags |= TWSBR_F_I2C_ERROR;
		if (a->state != TWSBR_S_FAULT) {
			emit(o, TWSBR_EV_I2C_ERROR, in->imu_ok ? 0x100 : in->imu_status);
			if (was_on) emit(o, TWSBR_EV_MOTOR_CUTOFF, TWSBR_EV_I2C_ERROR);
			a->state = TWSBR_S_FAULT;
		}
		a->count = 0;
		goto cut;
	}
	int16_t g = sat16((int32_t)TWSBR_GYRO_SIGN * in->gyro[TWSBR_GYRO_AXIS]);
	if (a->state == TWSBR_S_FAULT) {
		if (++a->count < TWSBR_FAULT_OK_TICKS) goto cut;
		a->th = tilt_acc(in->acc);
		if (!a->calibrated) {
			a->state = TWSBR_S_CALIB; /* the fault came before calibration finished */
			a->count = 0;
			a->gyro_sum = 0;
			a->acc_sum[0] = a->acc_sum[1] = 0;
			goto cut;
		}
		if (abs32(a->th) < TWSBR_FALL_U) go_running(a);
		else a->state = TWSBR_S_FALLEN, a->count = 0;
		denc = 0;
	}
	if (a->state == TWSBR_S_CALIB) {
		/* robot held still: average the gyro (bias) and the accelerometer (initial tilt) */
		a->gyro_sum += g;
		a->acc_sum[0] += TWSBR_TILT_NUM_SIGN * in->acc[TWSBR_TILT_NUM_AXIS];
		a->acc_sum[1] += TWSBR_TILT_DEN_SIGN * in->acc[TWSBR_TILT_DEN_AXIS];
		if (++a->count < TWSBR_CALIB_N) goto cut;
		a->bias = (int16_t)div_round(a->gyro_sum, TWSBR_CALIB_N);
		a->calibrated = 1;
		a->th = twsbr_atan2((int16_t)div_round(a->acc_sum[0], TWSBR_CALIB_N),
			(int16_t)div_round(a->acc_sum[1], TWSBR_CALIB_N));
		if (abs32(a->th) < TWSBR_FALL_U) go_running(a);
		else a->state = TWSBR_S_FALLEN, a->count = 0;
		goto cut; /* control starts with the next tick */
	}

	/* complementary filter, 2^-24 rad */
	int16_t om = sat16((int32_t)g - a->bias);
	int32_t p = a->th + (((int32_t)om * TWSBR_KG + 128) >> 8);
	int32_t d = tilt_acc(in->acc) - p;
	if (d > 16777216L) d = 16777216L;
	if (d < -16777216L) d = -16777216L;
	p += ((d >> 8) * TWSBR_FILTER_W14) >> 6;
	if (p > TH_LIMIT_U) p = TH_LIMIT_U;
	if (p < -TH_LIMIT_U) p = -TH_LIMIT_U;
	a->th = p;

	if (denc > 4096) denc = 4096;
	if (denc < -4096) denc = -4096;
	o->theta = sat16((((p >> TWSBR_TH_P) * TWSBR_TH_K) + TWSBR_TH_R) >> TWSBR_TH_S);
	o->omega = sat16((((int32_t)om * TWSBR_OM_K) + TWSBR_OM_R) >> TWSBR_OM_S);
	o->speed = sat16((denc * TWSBR_SP_KE + (int32_t)om * TWSBR_SP_KW + TWSBR_SP_R) >> TWSBR_SP_S);

	if (a->state == TWSBR_S_RUN && abs32(p) > TWSBR_FALL_U) {
		a->state = TWSBR_S_FALLEN;
		a->count = 0;
		emit(o, TWSBR_EV_FALL, tel_theta(p));
		emit(o, TWSBR_EV_MOTOR_CUTOFF, TWSBR_EV_FALL);
	} else if (a->state == TWSBR_S_FALLEN) {
		if (abs32(p) < TWSBR_REARM_U && om < TWSBR_STILL_LSB && om > -TWSBR_STILL_LSB) {
			if (++a->count >= TWSBR_STILL_TICKS) {
				go_running(a);
				emit(o, TWSBR_EV_UPRIGHT, tel_theta(p));
			}
		} else {
			a->count = 0;
		}
	}
	if (a->state != TWSBR_S_RUN) goto cut;

	TWSBR_MARK(0x04);
	u = twsbr_control_step(o->theta, o->omega, o->speed);
	TWSBR_MARK(0x05);
	o->u = u;
	{
		int16_t r = 0;
		if (a->streaming) {
			r = twsbr_exc_next(&a->exc);
			if (a->exc.cfg.kind) o->flags |= TWSBR_F_EXCITING;
		}
		int16_t v = (int16_t)(u + r);
		uint8_t sat = 0;
		if (v > 255) v = 255, sat = 1;
		if (v < -255) v = -255, sat = 1;
		if (u >= 255 || u <= -255) sat = 1;
		if (sat) {
			o->flags |= TWSBR_F_SATURATED;
			if (!a->saturated_prev) emit(o, TWSBR_EV_SATURATION, v);
		}
		a->saturated_prev = sat;
		o->pwm = v;
		o->r = r;
		o->motors_on = 1;
		o->theta_tel = tel_theta(a->th);
		return;
	}
cut:
	if (a->streaming) twsbr_exc_next(&a->exc); /* k counts ticks since START */
	o->flags |= TWSBR_F_MOTOR_CUT;
	if (a->state == TWSBR_S_FALLEN) o->flags |= TWSBR_F_FALLEN;
	a->saturated_prev = 0;
	o->pwm = 0;
	o->r = 0;
	o->motors_on = 0;
	o->theta_tel = tel_theta(a->th);
}
