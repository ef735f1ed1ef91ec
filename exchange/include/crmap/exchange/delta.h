// Map deltas between robots (docs/exchange-protocol.md): the evidence a robot's own sensors
// produced, as quantised factors in small self-contained authenticated packets, and a receiver that
// applies each packet exactly once.
//
// A CRM update multiplies a belief by a linear factor f(m) ∝ a·m + b; up to scale it is one number, the
// likelihood ratio L = f(1)/f(0) = (a + b)/b, f(m) ∝ 1 + (L − 1)·m. A delta is a multiset of
// (voxel, code of log L). Factors commute, so order does not matter to the model; they are not
// idempotent, so a duplicate must never be applied (sliding-window deduplication per origin and
// sender session; docs/exchange-protocol.md states the replay guarantees and the bounds).
//
// This header gathers the protocol's pieces, each in its own header:
//   codec.h     factor ↔ code (CodecOptions, FactorCodec)
//   packet.h    packets: header, delta and scan packets, the team MAC (TeamKey), statuses
//   sender.h    a robot's own evidence into packets (SenderOptions, DeltaSender)
//   receiver.h  teammates' packets into the map, once each (ReceiverOptions, DeltaReceiver, saved state)
//   policy.h    a robot's choice per scan (scan packet or voxel factors) and its receive glue
// The links that carry packets share one shape (link.h): LossyLink (channel.h), UdpLink (udp.h),
// DdsLink (dds.h).
#pragma once

#include "crmap/exchange/codec.h"
#include "crmap/exchange/packet.h"
#include "crmap/exchange/policy.h"
#include "crmap/exchange/receiver.h"
#include "crmap/exchange/sender.h"
