# One crmap map-delta packet (crmap/exchange/delta.h: a delta or a scan packet, with its team MAC tag).
# Published on rt/<namespace>/map_delta by crmap's DdsLink; decode it with crmap::exchange::decode_packet.
uint8[] data
