#include "protocol.h"

namespace fw {

uint16_t crc16(const uint8_t* data, size_t n) {
  uint16_t crc = 0xFFFF;
  while (n--) {
    crc ^= static_cast<uint16_t>(*data++) << 8;
    for (uint8_t bit = 0; bit < 8; bit++) {
      crc = (crc & 0x8000) ? static_cast<uint16_t>((crc << 1) ^ 0x1021)
                           : static_cast<uint16_t>(crc << 1);
    }
  }
  return crc;
}

size_t cobs_encode(const uint8_t* in, size_t n, uint8_t* out) {
  size_t code_at = 0;
  size_t o = 1;
  uint8_t code = 1;
  for (size_t i = 0; i < n; i++) {
    if (in[i] == 0) {
      out[code_at] = code;
      code_at = o++;
      code = 1;
    } else {
      out[o++] = in[i];
      if (++code == 0xFF) {
        out[code_at] = code;
        code_at = o++;
        code = 1;
      }
    }
  }
  out[code_at] = code;
  return o;
}

int cobs_decode(const uint8_t* in, size_t n, uint8_t* out) {
  size_t i = 0;
  size_t o = 0;
  while (i < n) {
    const uint8_t code = in[i];
    if (code == 0 || i + code > n) return -1;
    for (size_t k = i + 1; k < i + code; k++) {
      if (in[k] == 0) return -1;
      out[o++] = in[k];
    }
    i += code;
    if (code != 0xFF && i < n) out[o++] = 0;
  }
  return static_cast<int>(o);
}

int body_length(uint8_t type) {
  switch (type) {
    case kPing: case kGetStats: case kValveHold: case kReadAnalog: case kReadCounts:
    case kZeroCounts:
      return 0;
    case kHello: case kEnable: case kVacuum:
      return 1;
    case kValveSetpoint: case kValveVolts: case kAck: case kReady:
      return 2;
    case kStream: case kError:
      return 4;
    case kConfigure:
      return 5;
    case kSetRates: case kSetPosition:
      return 8;
    case kHelloReply: case kStats: case kAnalog: case kAnalogStream:
      return 10;
    case kMoveTo:
      return 12;
    case kCounts: case kCountsStream:
      return 14;
    default:
      return -1;
  }
}

FrameReader::Result FrameReader::feed(uint8_t byte) {
  if (byte != 0) {
    if (overflowed_) return kNone;
    if (length_ >= kMaxEncoded) {  // drop it now, and everything up to the next 0x00
      overflowed_ = true;
      length_ = 0;
      return kFramingError;
    }
    buffer_[length_++] = byte;
    return kNone;
  }
  if (overflowed_) {
    overflowed_ = false;
    return kNone;
  }
  if (length_ == 0) return kNone;  // an empty frame flushes
  const Result result = decode();
  length_ = 0;
  return result;
}

FrameReader::Result FrameReader::decode() {
  const int n = cobs_decode(buffer_, length_, decoded_);
  if (n < 4) return kFramingError;
  const uint16_t crc = static_cast<uint16_t>((decoded_[n - 2] << 8) | decoded_[n - 1]);
  if (crc16(decoded_, static_cast<size_t>(n - 2)) != crc) return kCrcError;
  const int expected = body_length(decoded_[0]);
  if (expected < 0 || expected != n - 4) return kFramingError;
  packet_.type = decoded_[0];
  packet_.seq = decoded_[1];
  packet_.length = static_cast<uint8_t>(expected);
  packet_.body = decoded_ + 2;
  return kFrame;
}

size_t encode_frame(uint8_t type, uint8_t seq, const uint8_t* body, size_t n, uint8_t* out) {
  uint8_t payload[kMaxPayload];
  payload[0] = type;
  payload[1] = seq;
  for (size_t i = 0; i < n; i++) payload[2 + i] = body[i];
  const uint16_t crc = crc16(payload, n + 2);
  payload[n + 2] = static_cast<uint8_t>(crc >> 8);
  payload[n + 3] = static_cast<uint8_t>(crc);
  const size_t length = cobs_encode(payload, n + 4, out);
  out[length] = 0;
  return length + 1;
}

}  // namespace fw
