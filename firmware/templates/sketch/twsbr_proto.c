/* twsbr_proto.c -- see twsbr_proto.h. */
#include "twsbr_proto.h"

#ifdef __AVR__
#include <util/crc16.h>
#endif

uint16_t twsbr_crc16(const uint8_t *data, uint8_t len)
{
	uint16_t crc = 0xFFFF;
	for (uint8_t i = 0; i < len; i++) {
#ifdef __AVR__
		crc = _crc_xmodem_update(crc, data[i]);
#else
		crc ^= (uint16_t)data[i] << 8;
		for (uint8_t b = 0; b < 8; b++) crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
#endif
	}
	return crc;
}

uint8_t twsbr_frame_encode(const uint8_t *payload, uint8_t len, uint8_t *out)
{
	uint16_t crc = twsbr_crc16(payload, len);
	uint8_t code_idx = 0, code = 1, o = 1;
	for (uint8_t i = 0; i < len + 2; i++) {
		uint8_t b = i < len ? payload[i] : (i == len ? (uint8_t)crc : (uint8_t)(crc >> 8));
		if (b == 0) {
			out[code_idx] = code;
			code_idx = o++;
			code = 1;
		} else {
			out[o++] = b;
			code++;
		}
	}
	out[code_idx] = code;
	out[o++] = 0;
	return o;
}

void twsbr_rx_init(twsbr_rx_t *rx)
{
	rx->n = 0;
	rx->overflow = 0;
}

int8_t twsbr_rx_feed(twsbr_rx_t *rx, uint8_t byte)
{
	if (byte != 0) {
		if (rx->n < TWSBR_MAX_WIRE) rx->buf[rx->n++] = byte;
		else rx->overflow = 1;
		return 0;
	}
	/* delimiter: decode what was gathered */
	uint8_t n = rx->n, bad = rx->overflow, o = 0, i = 0;
	rx->n = 0;
	rx->overflow = 0;
	if (n == 0) return 0; /* empty frame: resynchronisation */
	if (bad) return -1;
	while (i < n) {
		uint8_t code = rx->buf[i];
		if (code == 0 || i + code > n) return -1;
		for (uint8_t j = 1; j < code; j++) rx->payload[o++] = rx->buf[i + j];
		i += code;
		if (code != 0xFF && i < n) rx->payload[o++] = 0;
	}
	if (o < 4) return -1;
	uint16_t crc = twsbr_crc16(rx->payload, o - 2);
	if (twsbr_get16(rx->payload + o - 2) != crc) return -1;
	return (int8_t)(o - 2);
}
