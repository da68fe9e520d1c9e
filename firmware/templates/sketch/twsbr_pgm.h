/* twsbr_pgm.h -- tables in flash on the AVR, plain const arrays on a host. */
#ifndef TWSBR_PGM_H
#define TWSBR_PGM_H
#ifdef __AVR__
#include <avr/pgmspace.h>
#define TWSBR_PROGMEM PROGMEM
#define TWSBR_PGM_READ_WORD(p) pgm_read_word(p)
#define TWSBR_PGM_READ_BYTE(p) pgm_read_byte(p)
#else
#define TWSBR_PROGMEM
#define TWSBR_PGM_READ_WORD(p) (*(p))
#define TWSBR_PGM_READ_BYTE(p) (*(p))
#endif
#endif
