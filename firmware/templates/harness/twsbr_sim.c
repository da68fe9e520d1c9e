/*
 * twsbr_sim.c -- simavr harness for the twsbr firmware.
 *
 * Runs an unmodified firmware ELF on a simulated ATmega328P at 16 MHz and
 * exchanges per-tick data with a driver (twsbr.firmware.harness) over
 * stdin/stdout, one text line per message, so that the one plant model
 * (Python, twsbr.plant) drives the simulated chip:
 *
 *   - an MPU-6050 register file at I2C address 0x68 behind simavr's TWI
 *     master (WHO_AM_I, PWR_MGMT_1 sleep/reset, config registers, burst
 *     reads with auto-increment from 0x3B), with fault injection: the
 *     device can leave the bus (address NACK) or reset itself (registers
 *     back to power-on values, asleep, data registers zero);
 *   - quadrature encoder waveforms on the encoder pins, spread evenly over a
 *     span of cycles, so the sketch counts edges in its own interrupts;
 *   - the motor command read back from the chip: the PWM duty from the
 *     timer compare registers (or the pin level when the compare output is
 *     disconnected, as analogWrite(0/255) does), the TB6612FNG direction
 *     pins and standby;
 *   - the UART0 output captured byte by byte, and host bytes injected;
 *   - exact cycle counts from writes to GPIOR0 (an otherwise unused
 *     register): an even value opens a measurement, value+1 closes it;
 *   - a byte mailbox for micro-benchmarks: reads of GPIOR1 pop bytes the
 *     driver queued, writes to GPIOR2 push bytes back.
 *
 * Commands (stdin), one per line:
 *   S ax ay az temp gx gy gz   set the MPU-6050 measurement (int16 each)
 *   N encl encr span          move the encoders to these counts over span cycles
 *   F mode                    fault: 0 none, 1 NACK (device off the bus), 2 reset
 *   U hex                     inject bytes into the UART receiver
 *   I hex                     queue bytes for GPIOR1 reads (mailbox)
 *   R maxcycles               run until the end of the next tick (marker 0x03),
 *                             the done marker (0xFE), a crash, or maxcycles
 *   Q                         print the MPU-6050 register file and statistics, exit
 * Replies (stdout):
 *   T cycle reason pwm_l pwm_r stby tick_start tick_cycles ctrl_cycles resets uart_hex
 *   D id n d1 d2 ...          durations (cycles) of marker pair id since last R
 *   O hex                     bytes the firmware wrote to GPIOR2 since last R
 *   M hex128 transactions bytes_read bytes_written nacks resets cycle wdtcsr
 *                             register file and statistics (reply to Q)
 *
 * Usage: twsbr_sim [--pins k=v,...] [--freq HZ] [--mcu NAME] firmware.elf
 *
 * Pin map keys (Arduino UNO pin numbers, A0=14): pwm_l in1_l in2_l pwm_r in1_r
 * in2_r stby enc_l_a enc_l_b enc_r_a enc_r_b; inv_l/inv_r = 1 flip a motor's
 * direction, enc_l_sign/enc_r_sign = -1 flip an encoder.
 */
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_irq.h"
#include "avr_ioport.h"
#include "avr_twi.h"
#include "avr_uart.h"

#define MPU_ADDR 0x68
#define REG_GPIOR0 0x3E
#define REG_GPIOR1 0x4A
#define REG_GPIOR2 0x4B
#define MARK_TICK_BEGIN 0x02
#define MARK_TICK_END 0x03
#define MARK_CTRL_BEGIN 0x04
#define MARK_CTRL_END 0x05
#define MARK_DONE 0xFE
#define NMARK 64

/* ------------------------------------------------------------------ */
/* growable byte buffer                                                */
typedef struct {
	uint8_t *b;
	size_t n, cap, rd;
} buf_t;

static void buf_push(buf_t *q, uint8_t v)
{
	if (q->n == q->cap) {
		q->cap = q->cap ? 2 * q->cap : 256;
		q->b = realloc(q->b, q->cap);
		if (!q->b) {
			fprintf(stderr, "twsbr_sim: out of memory\n");
			exit(3);
		}
	}
	q->b[q->n++] = v;
}

static void buf_clear(buf_t *q) { q->n = q->rd = 0; }

static void put_hex(const buf_t *q)
{
	static const char hx[] = "0123456789abcdef";
	if (q->n == 0) {
		fputc('-', stdout);
		return;
	}
	for (size_t i = 0; i < q->n; i++) {
		fputc(hx[q->b[i] >> 4], stdout);
		fputc(hx[q->b[i] & 15], stdout);
	}
}

static int hexval(int c)
{
	if (c >= '0' && c <= '9') return c - '0';
	if (c >= 'a' && c <= 'f') return c - 'a' + 10;
	if (c >= 'A' && c <= 'F') return c - 'A' + 10;
	return -1;
}

/* ------------------------------------------------------------------ */
/* global state                                                         */
static avr_t *avr;

typedef struct {
	avr_irq_t *irq;
	uint8_t regs[128];
	uint8_t sensor[14];
	uint8_t ptr;
	uint8_t selected;
	int expect_ptr;
	int fault_nack;
	unsigned long transactions, bytes_read, bytes_written, nacks, resets;
} mpu_t;
static mpu_t mpu;

typedef struct {
	int pin_a, pin_b, sign;
	long q, target; /* quadrature position, 2 per count */
	avr_cycle_count_t interval;
	int active;
} enc_t;
static enc_t enc[2];

static struct {
	int pwm[2], in1[2], in2[2], inv[2], stby;
} pins = {{9, 10}, {7, 13}, {6, 12}, {0, 0}, 8};

static buf_t uart_out, mbox_in, mbox_out;
static struct {
	avr_cycle_count_t open[NMARK];
	int is_open[NMARK];
	long *d[NMARK];
	size_t n[NMARK], cap[NMARK];
} marks;
static volatile int sync_reason; /* 0 running, 1 tick, 2 done */
static avr_cycle_count_t tick_start, tick_cycles, ctrl_cycles;
static unsigned long reset_count;

/* ------------------------------------------------------------------ */
/* MPU-6050                                                             */
static void mpu_power_on(void)
{
	memset(mpu.regs, 0, sizeof mpu.regs);
	mpu.regs[0x6B] = 0x40; /* PWR_MGMT_1: SLEEP */
	mpu.regs[0x75] = 0x68; /* WHO_AM_I */
	mpu.ptr = 0;
}

static int mpu_awake(void) { return !(mpu.regs[0x6B] & 0x40); }

static void mpu_latch(void)
{
	if (mpu_awake()) memcpy(mpu.regs + 0x3B, mpu.sensor, 14);
}

static void mpu_write_reg(uint8_t r, uint8_t v)
{
	r &= 0x7F;
	if (r == 0x75 || (r >= 0x3B && r <= 0x48)) return; /* read-only */
	if (r == 0x6B && (v & 0x80)) {                     /* DEVICE_RESET */
		mpu_power_on();
		return;
	}
	mpu.regs[r] = v;
	if (r == 0x6B) mpu_latch();
}

static void mpu_twi_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	(void)param;
	avr_twi_msg_irq_t v;
	v.u.v = value;
	if (v.u.twi.msg & TWI_COND_STOP) mpu.selected = 0;
	if (v.u.twi.msg & TWI_COND_START) {
		mpu.selected = 0;
		if ((v.u.twi.addr >> 1) == MPU_ADDR) {
			if (mpu.fault_nack) {
				mpu.nacks++;
			} else {
				mpu.selected = v.u.twi.addr;
				mpu.transactions++;
				if (!(v.u.twi.addr & 1)) mpu.expect_ptr = 1;
				avr_raise_irq(mpu.irq + TWI_IRQ_INPUT,
					avr_twi_irq_msg(TWI_COND_ACK, mpu.selected, 1));
			}
		}
	}
	if (!mpu.selected) return;
	if (v.u.twi.msg & TWI_COND_WRITE) {
		avr_raise_irq(mpu.irq + TWI_IRQ_INPUT, avr_twi_irq_msg(TWI_COND_ACK, mpu.selected, 1));
		if (mpu.expect_ptr) {
			mpu.ptr = v.u.twi.data & 0x7F;
			mpu.expect_ptr = 0;
		} else {
			mpu_write_reg(mpu.ptr, v.u.twi.data);
			mpu.ptr = (mpu.ptr + 1) & 0x7F;
			mpu.bytes_written++;
		}
	}
	if (v.u.twi.msg & TWI_COND_READ) {
		uint8_t d = mpu.regs[mpu.ptr & 0x7F];
		mpu.ptr = (mpu.ptr + 1) & 0x7F;
		mpu.bytes_read++;
		avr_raise_irq(mpu.irq + TWI_IRQ_INPUT, avr_twi_irq_msg(TWI_COND_READ, mpu.selected, d));
	}
}

static const char *mpu_irq_names[2] = {"8<mpu.in", "32>mpu.out"};

static void mpu_attach(void)
{
	mpu.irq = avr_alloc_irq(&avr->irq_pool, 0, 2, mpu_irq_names);
	avr_irq_register_notify(mpu.irq + TWI_IRQ_OUTPUT, mpu_twi_hook, NULL);
	avr_connect_irq(mpu.irq + TWI_IRQ_INPUT, avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT));
	avr_connect_irq(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT), mpu.irq + TWI_IRQ_OUTPUT);
	mpu_power_on();
}

/* ------------------------------------------------------------------ */
/* pins of an Arduino UNO                                               */
static char pin_port(int pin) { return pin < 8 ? 'D' : pin < 14 ? 'B' : 'C'; }
static int pin_bit(int pin) { return pin < 8 ? pin : pin < 14 ? pin - 8 : pin - 14; }
static uint8_t port_reg(int pin) { return pin < 8 ? 0x2B : pin < 14 ? 0x25 : 0x28; } /* PORTx */

static int pin_out(int pin)
{
	if (pin < 0) return 1; /* not wired: tied high */
	return (avr->data[port_reg(pin)] >> pin_bit(pin)) & 1;
}

/* duty [0, 255] on a PWM pin, from its timer's compare output */
static int pwm_duty(int pin)
{
	uint8_t tccra, ocr, com;
	switch (pin) {
	case 6: tccra = avr->data[0x44]; ocr = avr->data[0x47]; com = 0x80; break; /* OC0A */
	case 5: tccra = avr->data[0x44]; ocr = avr->data[0x48]; com = 0x20; break; /* OC0B */
	case 9: tccra = avr->data[0x80]; ocr = avr->data[0x88]; com = 0x80; break; /* OC1A */
	case 10: tccra = avr->data[0x80]; ocr = avr->data[0x8A]; com = 0x20; break; /* OC1B */
	case 11: tccra = avr->data[0xB0]; ocr = avr->data[0xB3]; com = 0x80; break; /* OC2A */
	case 3: tccra = avr->data[0xB0]; ocr = avr->data[0xB4]; com = 0x20; break; /* OC2B */
	default: return pin_out(pin) ? 255 : 0;
	}
	if (tccra & com) return ocr;
	return pin_out(pin) ? 255 : 0;
}

/* signed command a TB6612FNG channel applies: +duty forward, -duty reverse */
static int motor_cmd(int m)
{
	if (!pin_out(pins.stby)) return 0;
	int a = pin_out(pins.in1[m]), b = pin_out(pins.in2[m]);
	int duty = pwm_duty(pins.pwm[m]);
	int s = (a && !b) ? 1 : (!a && b) ? -1 : 0; /* both low: stop, both high: brake */
	if (pins.inv[m]) s = -s;
	return s * duty;
}

/* ------------------------------------------------------------------ */
/* encoders                                                             */
/* The encoders drive their pins: declare them "external" so that simavr's
 * pull-up model (which re-raises every input pin whose PORT bit is set on
 * each PORT/DDR write) reports the driven level instead of 1. */
static uint8_t ext_mask[3], ext_value[3]; /* ports B, C, D */

static void drive_pin(int pin, int level)
{
	if (pin < 0) return;
	char port = pin_port(pin);
	int i = port - 'B', b = pin_bit(pin);
	ext_mask[i] |= (uint8_t)(1 << b);
	if (level) ext_value[i] |= (uint8_t)(1 << b);
	else ext_value[i] &= (uint8_t)~(1 << b);
	avr_ioport_external_t ext = {.name = port, .mask = ext_mask[i], .value = ext_value[i]};
	avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL(port), &ext);
	avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), b), level);
}

static void enc_set_pins(enc_t *e)
{
	static const int ga[4] = {0, 1, 1, 0}, gb[4] = {0, 0, 1, 1};
	int ph = (int)(((e->q % 4) + 4) % 4);
	drive_pin(e->pin_a, ga[ph]);
	drive_pin(e->pin_b, gb[ph]);
}

static avr_cycle_count_t enc_timer(struct avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)a;
	enc_t *e = param;
	if (e->q == e->target) {
		e->active = 0;
		return 0;
	}
	e->q += e->q < e->target ? 1 : -1;
	enc_set_pins(e);
	if (e->q == e->target) {
		e->active = 0;
		return 0;
	}
	return when + e->interval;
}

static void enc_move(enc_t *e, long count, avr_cycle_count_t span)
{
	e->target = 2 * count * e->sign;
	long steps = labs(e->target - e->q);
	if (e->active) avr_cycle_timer_cancel(avr, enc_timer, e);
	e->active = 0;
	if (steps == 0) return;
	e->interval = span / (avr_cycle_count_t)(steps + 1);
	if (e->interval < 1) e->interval = 1;
	e->active = 1;
	avr_cycle_timer_register(avr, e->interval, enc_timer, e);
}

/* ------------------------------------------------------------------ */
/* UART, markers, mailbox                                               */
static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	(void)param;
	buf_push(&uart_out, (uint8_t)value);
}

static void mark_add(int id, long d)
{
	if (marks.n[id] == marks.cap[id]) {
		marks.cap[id] = marks.cap[id] ? 2 * marks.cap[id] : 64;
		marks.d[id] = realloc(marks.d[id], marks.cap[id] * sizeof(long));
		if (!marks.d[id]) exit(3);
	}
	marks.d[id][marks.n[id]++] = d;
}

static void gpior0_write(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
	(void)param;
	a->data[addr] = v;
	if (v == MARK_DONE) {
		sync_reason = 2;
		return;
	}
	int id = v >> 1;
	if (v == 0 || id >= NMARK) return;
	if (!(v & 1)) {
		marks.open[id] = a->cycle;
		marks.is_open[id] = 1;
		if (v == MARK_TICK_BEGIN) tick_start = a->cycle;
	} else if (marks.is_open[id]) {
		long d = (long)(a->cycle - marks.open[id]);
		marks.is_open[id] = 0;
		mark_add(id, d);
		if (v == MARK_TICK_END) {
			tick_cycles = d;
			sync_reason = 1;
		}
		if (v == MARK_CTRL_END) ctrl_cycles = d;
	}
}

static uint8_t gpior1_read(struct avr_t *a, avr_io_addr_t addr, void *param)
{
	(void)a;
	(void)addr;
	(void)param;
	if (mbox_in.rd < mbox_in.n) return mbox_in.b[mbox_in.rd++];
	return 0;
}

static void gpior2_write(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
	(void)param;
	a->data[addr] = v;
	buf_push(&mbox_out, v);
}

/* simavr's messages go to stderr (stdout carries the protocol); errors only */
static void to_stderr(struct avr_t *a, const int level, const char *format, va_list ap)
{
	(void)a;
	if (level <= LOG_ERROR) vfprintf(stderr, format, ap);
}

/* keep the simulation as fast as the host allows: no real-time sleeping */
static void no_sleep(struct avr_t *a, avr_cycle_count_t howLong)
{
	(void)a;
	(void)howLong;
}

/* ------------------------------------------------------------------ */
static void parse_pins(char *spec)
{
	for (char *tok = strtok(spec, ","); tok; tok = strtok(NULL, ",")) {
		char *eq = strchr(tok, '=');
		if (!eq) continue;
		*eq = 0;
		int v = atoi(eq + 1);
		if (!strcmp(tok, "pwm_l")) pins.pwm[0] = v;
		else if (!strcmp(tok, "pwm_r")) pins.pwm[1] = v;
		else if (!strcmp(tok, "in1_l")) pins.in1[0] = v;
		else if (!strcmp(tok, "in2_l")) pins.in2[0] = v;
		else if (!strcmp(tok, "in1_r")) pins.in1[1] = v;
		else if (!strcmp(tok, "in2_r")) pins.in2[1] = v;
		else if (!strcmp(tok, "inv_l")) pins.inv[0] = v;
		else if (!strcmp(tok, "inv_r")) pins.inv[1] = v;
		else if (!strcmp(tok, "stby")) pins.stby = v;
		else if (!strcmp(tok, "enc_l_a")) enc[0].pin_a = v;
		else if (!strcmp(tok, "enc_l_b")) enc[0].pin_b = v;
		else if (!strcmp(tok, "enc_r_a")) enc[1].pin_a = v;
		else if (!strcmp(tok, "enc_r_b")) enc[1].pin_b = v;
		else if (!strcmp(tok, "enc_l_sign")) enc[0].sign = v < 0 ? -1 : 1;
		else if (!strcmp(tok, "enc_r_sign")) enc[1].sign = v < 0 ? -1 : 1;
		else {
			fprintf(stderr, "twsbr_sim: unknown pin key %s\n", tok);
			exit(2);
		}
	}
}

static void reply_run(const char *reason)
{
	printf("T %llu %s %d %d %d %llu %llu %llu %lu ", (unsigned long long)avr->cycle, reason,
		motor_cmd(0), motor_cmd(1), pin_out(pins.stby), (unsigned long long)tick_start,
		(unsigned long long)tick_cycles, (unsigned long long)ctrl_cycles, reset_count);
	put_hex(&uart_out);
	fputc('\n', stdout);
	for (int id = 0; id < NMARK; id++) {
		if (!marks.n[id]) continue;
		printf("D %d %zu", id, marks.n[id]);
		for (size_t i = 0; i < marks.n[id]; i++) printf(" %ld", marks.d[id][i]);
		fputc('\n', stdout);
		marks.n[id] = 0;
	}
	if (mbox_out.n) {
		printf("O ");
		put_hex(&mbox_out);
		fputc('\n', stdout);
		buf_clear(&mbox_out);
	}
	printf(".\n");
	fflush(stdout);
	buf_clear(&uart_out);
}

static void run_until(unsigned long long maxcycles)
{
	avr_cycle_count_t stop = avr->cycle + maxcycles;
	sync_reason = 0;
	tick_cycles = ctrl_cycles = 0;
	for (;;) {
		uint32_t pc_before = avr->pc;
		int state = avr_run(avr);
		if (avr->pc == 0 && pc_before != 0 && state == cpu_Running) reset_count++;
		if (state == cpu_Done || state == cpu_Crashed) {
			reply_run(state == cpu_Done ? "done" : "crash");
			return;
		}
		if (sync_reason) {
			reply_run(sync_reason == 1 ? "tick" : "mark");
			return;
		}
		if (avr->cycle >= stop) {
			reply_run("timeout");
			return;
		}
	}
}

int main(int argc, char **argv)
{
	const char *mcu = "atmega328p";
	unsigned long freq = 16000000UL;
	const char *elf = NULL;
	enc[0] = (enc_t){2, 4, 1, 0, 0, 0, 0};
	enc[1] = (enc_t){3, 5, 1, 0, 0, 0, 0};
	for (int i = 1; i < argc; i++) {
		if (!strcmp(argv[i], "--pins") && i + 1 < argc) parse_pins(argv[++i]);
		else if (!strcmp(argv[i], "--freq") && i + 1 < argc) freq = strtoul(argv[++i], NULL, 10);
		else if (!strcmp(argv[i], "--mcu") && i + 1 < argc) mcu = argv[++i];
		else if (argv[i][0] == '-') {
			fprintf(stderr, "usage: twsbr_sim [--pins k=v,...] [--freq HZ] [--mcu NAME] firmware.elf\n");
			return 2;
		} else elf = argv[i];
	}
	if (!elf) {
		fprintf(stderr, "usage: twsbr_sim [--pins k=v,...] [--freq HZ] [--mcu NAME] firmware.elf\n");
		return 2;
	}
	avr_global_logger_set(to_stderr);
	elf_firmware_t f;
	memset(&f, 0, sizeof f);
	if (elf_read_firmware(elf, &f) != 0) {
		fprintf(stderr, "twsbr_sim: cannot read %s\n", elf);
		return 1;
	}
	avr = avr_make_mcu_by_name(mcu);
	if (!avr) {
		fprintf(stderr, "twsbr_sim: unknown mcu %s\n", mcu);
		return 1;
	}
	avr_init(avr);
	avr->log = 0;
	f.frequency = freq;
	avr_load_firmware(avr, &f);
	avr->frequency = freq;
	avr->sleep = no_sleep;

	uint32_t flags = 0;
	avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
	flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
	avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out_hook, NULL);

	avr_register_io_write(avr, REG_GPIOR0, gpior0_write, NULL);
	avr_register_io_read(avr, REG_GPIOR1, gpior1_read, NULL);
	avr_register_io_write(avr, REG_GPIOR2, gpior2_write, NULL);
	mpu_attach();
	for (int i = 0; i < 2; i++) enc_set_pins(&enc[i]);

	char *line = NULL;
	size_t cap = 0;
	ssize_t len;
	setvbuf(stdout, NULL, _IOFBF, 1 << 16);
	while ((len = getline(&line, &cap, stdin)) > 0) {
		char *p = line + 1;
		switch (line[0]) {
		case 'S': {
			int v[7];
			if (sscanf(p, "%d %d %d %d %d %d %d", &v[0], &v[1], &v[2], &v[3], &v[4], &v[5], &v[6]) != 7) {
				fprintf(stderr, "twsbr_sim: bad S line\n");
				return 2;
			}
			for (int i = 0; i < 7; i++) {
				uint16_t w = (uint16_t)(int16_t)v[i];
				mpu.sensor[2 * i] = w >> 8; /* big-endian, as the MPU-6050 */
				mpu.sensor[2 * i + 1] = w & 0xFF;
			}
			mpu_latch();
			break;
		}
		case 'N': {
			long a, b;
			unsigned long long span;
			if (sscanf(p, "%ld %ld %llu", &a, &b, &span) != 3) return 2;
			enc_move(&enc[0], a, span);
			enc_move(&enc[1], b, span);
			break;
		}
		case 'F': {
			int mode = atoi(p);
			mpu.fault_nack = mode == 1;
			if (mode == 2) {
				mpu_power_on();
				mpu.resets++;
			}
			break;
		}
		case 'U':
		case 'I': {
			char *s = p;
			while (*s == ' ') s++;
			for (; hexval(s[0]) >= 0 && hexval(s[1]) >= 0; s += 2) {
				uint8_t byte = (uint8_t)(hexval(s[0]) * 16 + hexval(s[1]));
				if (line[0] == 'U')
					avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT), byte);
				else
					buf_push(&mbox_in, byte);
			}
			break;
		}
		case 'R':
			run_until(strtoull(p, NULL, 10));
			break;
		case 'Q':
			printf("M ");
			for (int i = 0; i < 128; i++) printf("%02x", mpu.regs[i]);
			printf(" %lu %lu %lu %lu %lu %llu %u\n", mpu.transactions, mpu.bytes_read, mpu.bytes_written,
				mpu.nacks, mpu.resets, (unsigned long long)avr->cycle, avr->data[0x60] /* WDTCSR */);
			fflush(stdout);
			return 0;
		case '\n':
			break;
		default:
			fprintf(stderr, "twsbr_sim: unknown command %c\n", line[0]);
			return 2;
		}
	}
	return 0;
}
