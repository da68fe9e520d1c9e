/* twsbr_excite.c -- see twsbr_excite.h. */
#include "twsbr_excite.h"
#include "twsbr_config.h"
#include "twsbr_control.h"
#include "twsbr_pgm.h"
#include "twsbr_excite_table.h"

static const uint16_t taps[17] = {0, 0, 0x3, 0x6, 0xC, 0x14, 0x30, 0x60, 0xB8, 0x110, 0x240, 0x500, 0xE08,
	0x1C80, 0x3802, 0x6000, 0xB400};

/* sin(pi/2 * j / 256) in Q15, j = 0..256 */
static const int16_t sin_quarter[257] TWSBR_PROGMEM = {
#include "twsbr_sin_table.h"
};

uint8_t twsbr_exc_parse(const uint8_t *b, twsbr_exc_cfg_t *c)
{
	c->kind = b[0];
	c->order = b[1];
	c->hold = b[2];
	c->amp = (uint16_t)(b[4] | (b[5] << 8));
	c->seed = (uint16_t)(b[6] | (b[7] << 8));
	c->f_lo = (uint16_t)(b[8] | (b[9] << 8));
	c->f_hi = (uint16_t)(b[10] | (b[11] << 8));
	c->period = (uint16_t)(b[12] | (b[13] << 8));
	if (c->kind > 3 || c->amp > 255) return 2;
	if (c->kind == 1 && (c->order < 2 || c->order > 16 || c->hold == 0)) return 2;
	if (c->kind >= 2 && (c->f_lo >= c->f_hi || c->period < 2)) return 2;
#if TWSBR_MS_N > 0
	if (c->kind == 2 && (c->period != TWSBR_MS_N || c->f_lo != TWSBR_MS_FLO || c->f_hi != TWSBR_MS_FHI)) return 2;
#else
	if (c->kind == 2) return 2; /* no multisine table in this firmware */
#endif
	return 0;
}

void twsbr_exc_pack(const twsbr_exc_cfg_t *c, uint8_t *b)
{
	b[0] = c->kind;
	b[1] = c->order;
	b[2] = c->hold;
	b[3] = 0;
	b[4] = (uint8_t)c->amp; b[5] = (uint8_t)(c->amp >> 8);
	b[6] = (uint8_t)c->seed; b[7] = (uint8_t)(c->seed >> 8);
	b[8] = (uint8_t)c->f_lo; b[9] = (uint8_t)(c->f_lo >> 8);
	b[10] = (uint8_t)c->f_hi; b[11] = (uint8_t)(c->f_hi >> 8);
	b[12] = (uint8_t)c->period; b[13] = (uint8_t)(c->period >> 8);
}

void twsbr_exc_restart(twsbr_exc_t *e)
{
	e->i = 0;
	e->r = 0;
	e->hold_left = 0;
	e->phase = 0;
	if (e->cfg.kind == 1) {
		uint16_t mask = (uint16_t)((1UL << e->cfg.order) - 1);
		e->lfsr = e->cfg.seed & mask;
		if (e->lfsr == 0) e->lfsr = 1;
	}
	if (e->cfg.kind == 3) {
		/* phase(i+1) - phase(i) = f0/fs + (f1 - f0)(2i + 1) / (2 N fs)  [turns] */
		uint64_t den_a = 100ULL * TWSBR_RATE_HZ;
		uint64_t den_b = 200ULL * TWSBR_RATE_HZ * e->cfg.period;
		e->inc_a = (uint32_t)((((uint64_t)e->cfg.f_lo << 32) + den_a / 2) / den_a);
		e->inc_b = (uint32_t)((((uint64_t)(e->cfg.f_hi - e->cfg.f_lo) << 32) + den_b / 2) / den_b);
	}
}

void twsbr_exc_set(twsbr_exc_t *e, const twsbr_exc_cfg_t *cfg)
{
	e->cfg = *cfg;
	twsbr_exc_restart(e);
}

int16_t twsbr_sin_q15(uint32_t phase)
{
	uint8_t quadrant = (uint8_t)(phase >> 30);
	uint32_t within = phase & 0x3FFFFFFFUL;        /* 30 bits within the quadrant */
	uint16_t j = (uint16_t)(within >> 22);         /* 0..255 */
	uint16_t frac = (uint16_t)((within >> 6) & 0xFFFF);
	if (quadrant & 1) { /* mirror: sin(pi/2 - x) */
		uint32_t m = 0x40000000UL - within;
		j = (uint16_t)(m >> 22);
		frac = (uint16_t)((m >> 6) & 0xFFFF);
	}
	int32_t a = (int16_t)TWSBR_PGM_READ_WORD(&sin_quarter[j]);
	int32_t b = (int16_t)TWSBR_PGM_READ_WORD(&sin_quarter[j < 256 ? j + 1 : 256]);
	int32_t s = a + (int32_t)((((b - a) * (int32_t)frac) + 32768L) >> 16);
	return (int16_t)((quadrant & 2) ? -s : s);
}

int16_t twsbr_exc_next(twsbr_exc_t *e)
{
	switch (e->cfg.kind) {
	case 1:
		if (e->hold_left == 0) {
			uint8_t bit = e->lfsr & 1;
			e->lfsr >>= 1;
			if (bit) e->lfsr ^= taps[e->cfg.order];
			e->r = bit ? (int16_t)e->cfg.amp : -(int16_t)e->cfg.amp;
			e->hold_left = e->cfg.hold;
		}
		e->hold_left--;
		return e->r;
#if TWSBR_MS_N > 0
	case 2: {
		int32_t w = (int16_t)TWSBR_PGM_READ_WORD(&twsbr_ms_table[e->i]);
		if (++e->i >= e->cfg.period) e->i = 0;
		int32_t v = (int32_t)e->cfg.amp * w; /* Q14 */
		e->r = (int16_t)((v + (v >= 0 ? 8192 : 8191)) >> 14);
		return e->r;
	}
#endif
	case 3: {
		int32_t v = (int32_t)e->cfg.amp * twsbr_sin_q15(e->phase);
		e->r = (int16_t)((v + (v >= 0 ? 16384 : 16383)) >> 15);
		e->phase += e->inc_a + e->inc_b * (2UL * e->i + 1);
		if (++e->i >= e->cfg.period) {
			e->i = 0;
			e->phase = 0;
		}
		return e->r;
	}
	default:
		e->r = 0;
		return 0;
	}
}
