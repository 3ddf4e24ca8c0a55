// docs/protocol.md, version 1: framing (COBS, 0x00 delimiter), CRC-16/CCITT-FALSE, the message
// types and their body lengths. No I/O, no allocation: shared by both boards and the host tests.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace fw {

constexpr uint8_t kProtocolVersion = 1;
constexpr size_t kMaxPayload = 64;  // type + seq + body + crc
constexpr size_t kMaxEncoded = kMaxPayload + kMaxPayload / 254 + 1;

enum Type : uint8_t {
  kHello = 0x01,
  kConfigure = 0x02,
  kPing = 0x03,
  kStream = 0x04,
  kGetStats = 0x05,
  kEnable = 0x10,
  kSetRates = 0x11,
  kMoveTo = 0x12,
  kSetPosition = 0x13,
  kValveSetpoint = 0x20,
  kValveVolts = 0x21,
  kValveHold = 0x22,
  kVacuum = 0x23,
  kReadAnalog = 0x24,
  kReadCounts = 0x30,
  kZeroCounts = 0x31,
  kHelloReply = 0x81,
  kAck = 0x82,
  kError = 0x83,
  kStats = 0x84,
  kAnalog = 0x85,
  kCounts = 0x86,
  kReady = 0xC0,
  kAnalogStream = 0xC1,
  kCountsStream = 0xC2,
};

enum Status : uint16_t {
  kArmed = 1u << 0,
  kWatchdogTripped = 1u << 1,
  kStreaming = 1u << 2,
  kPanEnabled = 1u << 3,
  kTiltEnabled = 1u << 4,
  kPanFault = 1u << 5,
  kTiltFault = 1u << 6,
  kMoving = 1u << 7,
  kVacuumOn = 1u << 8,
  kEstop = 1u << 9,
};

enum Feature : uint8_t {
  kStepPulses = 1u << 0,
  kValve = 1u << 1,
  kTransducer = 1u << 2,
  kPressure = 1u << 3,
  kVacuumRelay = 1u << 4,
  kCountsFeature = 1u << 5,
};

enum ErrorCode : uint8_t {
  kUnknownType = 1,
  kBadLength = 2,
  kOutOfRange = 3,
  kNotConfigured = 4,
  kErrWatchdogTripped = 5,
  kServoFault = 6,
  kNotFitted = 7,
  kWrongBoard = 8,
  kBusy = 9,
};

enum BoardKind : uint8_t { kPulseBoard = 1, kCounterBoard = 2 };

// CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.
uint16_t crc16(const uint8_t* data, size_t n);

// COBS: `out` must hold n + n / 254 + 1 bytes; returns the encoded length (no delimiter).
size_t cobs_encode(const uint8_t* in, size_t n, uint8_t* out);

// The inverse; -1 on a zero byte or a code that runs past the end. `out` holds n bytes.
int cobs_decode(const uint8_t* in, size_t n, uint8_t* out);

// The body length of a known type, -1 for a type the protocol does not have.
int body_length(uint8_t type);

inline bool is_request(uint8_t type) { return type >= 0x01 && type <= 0x7F; }

// Little-endian field access.
inline uint16_t get_u16(const uint8_t* p) { return static_cast<uint16_t>(p[0] | (p[1] << 8)); }
inline uint32_t get_u32(const uint8_t* p) {
  return static_cast<uint32_t>(p[0]) | (static_cast<uint32_t>(p[1]) << 8) |
         (static_cast<uint32_t>(p[2]) << 16) | (static_cast<uint32_t>(p[3]) << 24);
}
inline int32_t get_i32(const uint8_t* p) { return static_cast<int32_t>(get_u32(p)); }
inline int16_t get_i16(const uint8_t* p) { return static_cast<int16_t>(get_u16(p)); }
inline void put_u16(uint8_t* p, uint16_t v) {
  p[0] = static_cast<uint8_t>(v);
  p[1] = static_cast<uint8_t>(v >> 8);
}
inline void put_u32(uint8_t* p, uint32_t v) {
  for (uint8_t i = 0; i < 4; i++) p[i] = static_cast<uint8_t>(v >> (8 * i));
}

// A received frame: type, seq and body (CRC checked and stripped).
struct Packet {
  uint8_t type;
  uint8_t seq;
  uint8_t length;  // of the body
  const uint8_t* body;
};

// Splits a byte stream at 0x00 and decodes each frame, one byte at a time.
class FrameReader {
 public:
  enum Result : uint8_t { kNone, kFrame, kCrcError, kFramingError };
  // One byte in; kFrame when it completes a valid frame (then `packet()` holds it until the
  // next call).
  Result feed(uint8_t byte);
  const Packet& packet() const { return packet_; }
  void clear() {
    length_ = 0;
    overflowed_ = false;
  }

 private:
  Result decode();
  uint8_t buffer_[kMaxEncoded];
  uint8_t decoded_[kMaxEncoded];
  uint8_t length_ = 0;
  bool overflowed_ = false;
  Packet packet_{};
};

// Encodes one frame (type, seq, body, CRC; COBS; the 0x00 delimiter) into `out`, which holds
// kMaxEncoded + 1 bytes; returns its length on the line.
size_t encode_frame(uint8_t type, uint8_t seq, const uint8_t* body, size_t n, uint8_t* out);

}  // namespace fw
