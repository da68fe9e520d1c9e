/* twsbr_host.c -- test driver for the portable C of the sketch.
 *
 * The same source runs on a PC (bytes on stdin/stdout) and on the simulated
 * ATmega328P (bytes through the harness mailbox: reads of GPIOR1, writes of
 * GPIOR2; cycle markers on GPIOR0). Records, one op byte then data, all
 * little-endian:
 *   'r'                      twsbr_control_reset()
 *   's' theta omega speed    -> u            (int16 each) twsbr_control_step
 *   'i'                      twsbr_app_init()
 *   'S' / 'P'                start / stop streaming (excitation restarts)
 *   'E' block[14]            -> status(u8)   set the excitation
 *   'a' acc[3] gyro[3] enc_l enc_r imu_ok imu_status overrun
 *                            -> pwm r theta_tel theta omega speed u (int16), flags motors_on
 *                               n_events, 4 x (code u8, value int16)   twsbr_app_step
 *   'm'                      empty marker pair (AVR: measures the markers' own cycles)
 *   'q'                      end
 */
#include <stdint.h>
#include "twsbr_config.h"
#include "twsbr_app.h"
#include "twsbr_control.h"
#include "twsbr_excite.h"

#ifdef __AVR__
#include <avr/io.h>
static uint8_t get8(void) { return GPIOR1; }
static void put8(uint8_t v) { GPIOR2 = v; }
static void flush(void) {}
#else
#include <stdio.h>
#include <stdlib.h>
static uint8_t get8(void)
{
	int c = getchar();
	if (c == EOF) exit(0);
	return (uint8_t)c;
}
static void put8(uint8_t v) { putchar(v); }
static void flush(void) { fflush(stdout); }
#endif

static int16_t get16(void)
{
	uint8_t lo = get8();
	return (int16_t)(lo | ((uint16_t)get8() << 8));
}
static int32_t get32(void)
{
	uint32_t v = (uint16_t)get16();
	return (int32_t)(v | ((uint32_t)(uint16_t)get16() << 16));
}
static void put16(int16_t v)
{
	put8((uint8_t)v);
	put8((uint8_t)((uint16_t)v >> 8));
}

static twsbr_app_t app;

int main(void)
{
	twsbr_in_t in;
	twsbr_out_t o;
	twsbr_control_reset();
	twsbr_app_init(&app);
	for (;;) {
		uint8_t op = get8();
		switch (op) {
		case 'r':
			twsbr_control_reset();
			break;
		case 's': {
			int16_t th = get16(), om = get16(), sp = get16();
			TWSBR_MARK(0x04);
			int16_t u = twsbr_control_step(th, om, sp);
			TWSBR_MARK(0x05);
			put16(u);
			break;
		}
		case 'm': /* an empty marker pair: the cost of the markers themselves */
			TWSBR_MARK(0x0A);
			TWSBR_MARK(0x0B);
			break;
		case 'i':
			twsbr_app_init(&app);
			break;
		case 'S':
			twsbr_exc_restart(&app.exc);
			app.streaming = 1;
			break;
		case 'P':
			app.streaming = 0;
			twsbr_exc_restart(&app.exc);
			break;
		case 'E': {
			uint8_t b[14];
			twsbr_exc_cfg_t cfg;
			for (uint8_t i = 0; i < 14; i++) b[i] = get8();
			uint8_t st = twsbr_exc_parse(b, &cfg);
			if (st == 0) twsbr_exc_set(&app.exc, &cfg);
			put8(st);
			break;
		}
		case 'a':
			for (uint8_t i = 0; i < 3; i++) in.acc[i] = get16();
			for (uint8_t i = 0; i < 3; i++) in.gyro[i] = get16();
			in.enc_l = get32();
			in.enc_r = get32();
			in.imu_ok = get8();
			in.imu_status = get8();
			in.overrun = get8();
			TWSBR_MARK(0x08);
			twsbr_app_step(&app, &in, &o);
			TWSBR_MARK(0x09);
			put16(o.pwm);
			put16(o.r);
			put16(o.theta_tel);
			put16(o.theta);
			put16(o.omega);
			put16(o.speed);
			put16(o.u);
			put8(o.flags);
			put8(o.motors_on);
			put8(o.n_events);
			for (uint8_t i = 0; i < TWSBR_MAX_EVENTS; i++) {
				put8(i < o.n_events ? o.ev_code[i] : 0);
				put16(i < o.n_events ? o.ev_value[i] : 0);
			}
			break;
		case 'q':
			flush();
#ifdef __AVR__
			GPIOR0 = 0xFE;
			for (;;) {}
#else
			return 0;
#endif
		default:
			break;
		}
	}
}
