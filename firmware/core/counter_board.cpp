#include "counter_board.h"

namespace fw {

uint8_t CounterBoard::sample(uint8_t* body) {
  int32_t pan = 0;
  int32_t tilt = 0;
  io_.read_counts(pan, tilt);
  put_u32(body, static_cast<uint32_t>(pan));
  put_u32(body + 4, static_cast<uint32_t>(tilt));
  put_u16(body + 8, status());
  put_u32(body + 10, hal_.micros());
  return 14;
}

uint8_t CounterBoard::handle(const Packet& p, Reply& r) {
  switch (p.type) {
    case kReadCounts:
      r.type = kCounts;
      r.length = sample(r.body);
      return 0;
    case kZeroCounts:
      io_.zero_counts();
      ack(r);
      return 0;
    default:
      return kWrongBoard;
  }
}

}  // namespace fw
