/* twsbr_excite.h -- on-board excitation of docs/protocol.md section 6.
 * PRBS is bit-exact with the host; the chirp is computed in fixed point
 * and the multisine comes from a table made at generation time (both may
 * differ from the host's double-precision formula by about 1 count; the
 * applied r is reported in TELEMETRY). Portable C. */
#ifndef TWSBR_EXCITE_H
#define TWSBR_EXCITE_H
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
	uint8_t kind, order, hold;
	uint16_t amp, seed, f_lo, f_hi, period;
} twsbr_exc_cfg_t;

typedef struct {
	twsbr_exc_cfg_t cfg;
	uint16_t lfsr;
	uint16_t hold_left; /* ticks until the next PRBS bit */
	uint16_t i;         /* index within the multisine period / chirp sweep */
	int16_t r;
	uint32_t phase, inc_a, inc_b; /* chirp: phase [2^-32 turn], increments */
} twsbr_exc_t;

/* Parse and check a 14-byte excitation block: 0 ok, 2 bad argument. */
uint8_t twsbr_exc_parse(const uint8_t *block, twsbr_exc_cfg_t *cfg);
void twsbr_exc_pack(const twsbr_exc_cfg_t *cfg, uint8_t *block);
/* Install cfg and restart at k = 0. */
void twsbr_exc_set(twsbr_exc_t *e, const twsbr_exc_cfg_t *cfg);
void twsbr_exc_restart(twsbr_exc_t *e);
/* r_k for this tick, then k <- k + 1. */
int16_t twsbr_exc_next(twsbr_exc_t *e);
/* sin(2 pi phase / 2^32) in Q15 */
int16_t twsbr_sin_q15(uint32_t phase);

#ifdef __cplusplus
}
#endif
#endif
