// Unit tests of the portable core, built for the host: framing, CRC, every error code, the
// watchdog's timing, duplicate requests, streams, MOVE_TO, HLFB and e-stop.
// Prints one line per failure and "N passed, N failed"; exit status 1 on any failure.
#include <stdio.h>
#include <string.h>

#include <vector>

#include "../core/counter_board.h"
#include "../core/protocol.h"
#include "../core/pulse_board.h"
#include "../host/hal_host.h"

using namespace fw;

namespace {

int g_passed = 0;
int g_failed = 0;
const char* g_test = "";
bool g_ok = true;

#define CHECK(cond)                                                              \
  do {                                                                           \
    if (!(cond)) {                                                               \
      printf("FAILED %s: %s:%d: %s\n", g_test, __FILE__, __LINE__, #cond);       \
      g_ok = false;                                                              \
    }                                                                            \
  } while (0)

#define CHECK_EQ(a, b)                                                           \
  do {                                                                           \
    const long long va_ = static_cast<long long>(a);                             \
    const long long vb_ = static_cast<long long>(b);                             \
    if (va_ != vb_) {                                                            \
      printf("FAILED %s: %s:%d: %s == %s (%lld != %lld)\n", g_test, __FILE__,    \
             __LINE__, #a, #b, va_, vb_);                                        \
      g_ok = false;                                                              \
    }                                                                            \
  } while (0)

using Bytes = std::vector<uint8_t>;

struct Frame {
  uint8_t type;
  uint8_t seq;
  Bytes body;
};

Bytes frame(uint8_t type, uint8_t seq, const Bytes& body = {}) {
  uint8_t out[kMaxEncoded + 1];
  const size_t n = encode_frame(type, seq, body.data(), body.size(), out);
  return Bytes(out, out + n);
}

// Every valid frame in `data` (the host's decoder, here the core's own).
std::vector<Frame> frames(const uint8_t* data, size_t n) {
  std::vector<Frame> result;
  FrameReader reader;
  for (size_t i = 0; i < n; i++) {
    if (reader.feed(data[i]) == FrameReader::kFrame) {
      const Packet& p = reader.packet();
      result.push_back({p.type, p.seq, Bytes(p.body, p.body + p.length)});
    }
  }
  return result;
}

Bytes le16(uint16_t v) { return {static_cast<uint8_t>(v), static_cast<uint8_t>(v >> 8)}; }
Bytes le32(uint32_t v) {
  return {static_cast<uint8_t>(v), static_cast<uint8_t>(v >> 8), static_cast<uint8_t>(v >> 16),
          static_cast<uint8_t>(v >> 24)};
}
Bytes cat(Bytes a, const Bytes& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}
Bytes configure_body(uint16_t ms, uint8_t safe = 0, int16_t null_mv = 0) {
  return cat(cat(le16(ms), {safe}), le16(static_cast<uint16_t>(null_mv)));
}
Bytes rates_body(int32_t pan, int32_t tilt) {
  return cat(le32(static_cast<uint32_t>(pan)), le32(static_cast<uint32_t>(tilt)));
}

template <class Hal, class B>
struct Rig {
  Hal hal;
  B board;
  uint8_t seq = 0;
  template <class... Args>
  explicit Rig(Args... args) : board(hal, args...) {
    board.boot();
    hal.out.clear();
  }
  void send_bytes(const Bytes& bytes) {
    for (uint8_t b : bytes) board.receive(b);
  }
  // One request; its replies (usually exactly one).
  std::vector<Frame> request(uint8_t type, const Bytes& body = {}, int use_seq = -1) {
    hal.out.clear();
    send_bytes(frame(type, use_seq < 0 ? ++seq : static_cast<uint8_t>(use_seq), body));
    return frames(hal.out.data, hal.out.length);
  }
  Frame one(uint8_t type, const Bytes& body = {}) {
    auto replies = request(type, body);
    CHECK_EQ(replies.size(), 1);
    return replies.empty() ? Frame{0, 0, {}} : replies[0];
  }
  uint16_t ack(uint8_t type, const Bytes& body = {}) {
    Frame f = one(type, body);
    CHECK_EQ(f.type, kAck);
    CHECK_EQ(f.seq, seq);
    return f.body.size() == 2 ? get_u16(f.body.data()) : 0;
  }
  uint8_t error(uint8_t type, const Bytes& body = {}) {
    Frame f = one(type, body);
    CHECK_EQ(f.type, kError);
    if (f.body.size() != 4) return 0;
    CHECK_EQ(f.body[1], type);
    return f.body[0];
  }
  void arm(uint16_t ms = 100) {
    one(kHello, {1});
    ack(kConfigure, configure_body(ms));
  }
};

struct PulseRig : Rig<HostPulseHal, PulseBoard> {
  PulseRig() : Rig(50000u) {}
  // Time passes with the main loop running every `step_us`.
  void run_for(uint32_t us, uint32_t step_us = 100) {
    for (uint32_t t = 0; t < us; t += step_us) {
      hal.advance(step_us);
      board.poll();
    }
  }
};

struct CounterRig : Rig<HostCounterHal, CounterBoard> {
  CounterRig() : Rig() {}
  void run_for(uint32_t us, uint32_t step_us = 100) {
    for (uint32_t t = 0; t < us; t += step_us) {
      hal.now_us += step_us;
      board.poll();
    }
  }
};

// ------------------------------------------------------------------ framing and CRC

void test_crc_vectors() {
  const uint8_t digits[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
  CHECK_EQ(crc16(digits, 9), 0x29B1);
  CHECK_EQ(crc16(nullptr, 0), 0xFFFF);
  const uint8_t a[] = {'A'};
  CHECK_EQ(crc16(a, 1), 0xB915);
  uint8_t zeros[256] = {};
  CHECK_EQ(crc16(zeros, 256), 0x41E8);  // as harvestd.drivers.wire.crc16
}

void test_documented_frame() {
  // docs/protocol.md 2.1: SET_RATES pan=1000 tilt=-5, seq=7.
  const Bytes expected = {0x05, 0x11, 0x07, 0xe8, 0x03, 0x01, 0x07,
                          0xfb, 0xff, 0xff, 0xff, 0x4e, 0x1e, 0x00};
  CHECK(frame(kSetRates, 7, rates_body(1000, -5)) == expected);
}

void test_cobs_edges() {
  uint8_t out[600];
  uint8_t back[600];
  // Empty input: one code byte.
  CHECK_EQ(cobs_encode(nullptr, 0, out), 1);
  CHECK_EQ(out[0], 1);
  CHECK_EQ(cobs_decode(out, 1, back), 0);
  // All zeros.
  const uint8_t zeros[3] = {0, 0, 0};
  CHECK_EQ(cobs_encode(zeros, 3, out), 4);
  for (int i = 0; i < 4; i++) CHECK_EQ(out[i], 1);
  CHECK_EQ(cobs_decode(out, 4, back), 3);
  // 254 and 255 non-zero bytes: the 0xFF code and the block after it.
  for (int length : {253, 254, 255, 300}) {
    uint8_t data[300];
    for (int i = 0; i < length; i++) data[i] = static_cast<uint8_t>(1 + i % 255);
    const size_t n = cobs_encode(data, static_cast<size_t>(length), out);
    CHECK_EQ(n, static_cast<size_t>(length + 1 + (length >= 254 ? 1 : 0)));
    for (size_t i = 0; i < n; i++) CHECK(out[i] != 0);
    CHECK_EQ(cobs_decode(out, n, back), length);
    CHECK(memcmp(back, data, static_cast<size_t>(length)) == 0);
  }
  // A zero byte inside, and a code past the end.
  const uint8_t bad1[] = {0x03, 0x11, 0x00};
  CHECK_EQ(cobs_decode(bad1, 3, back), -1);
  const uint8_t bad2[] = {0x05, 0x11, 0x22};
  CHECK_EQ(cobs_decode(bad2, 3, back), -1);
}

void test_reader_resyncs_after_garbage() {
  PulseRig rig;
  Bytes junk = {0x12, 0x99, 0x05, 0xFF};
  rig.hal.out.clear();
  rig.send_bytes(cat(junk, frame(kHello, 3, {1})));  // glued to the garbage: lost
  CHECK_EQ(frames(rig.hal.out.data, rig.hal.out.length).size(), 0);
  rig.send_bytes(frame(kHello, 4, {1}));
  auto replies = frames(rig.hal.out.data, rig.hal.out.length);
  CHECK_EQ(replies.size(), 1);
  CHECK_EQ(replies[0].seq, 4);
  CHECK(rig.board.counters().crc_errors + rig.board.counters().framing_errors >= 1);
}

void test_empty_frames_ignored() {
  PulseRig rig;
  rig.send_bytes({0, 0, 0, 0});
  CHECK_EQ(rig.board.counters().framing_errors, 0);
  CHECK_EQ(rig.board.counters().crc_errors, 0);
  CHECK_EQ(rig.hal.out.length, 0);
  // A lone 0x00 flushes a partial frame: the next frame is read whole.
  rig.send_bytes({0x05, 0x11});
  rig.send_bytes({0});
  rig.hal.out.clear();
  rig.send_bytes(frame(kPing, 9));
  CHECK_EQ(frames(rig.hal.out.data, rig.hal.out.length).size(), 1);
}

void test_overflow_dropped_until_delimiter() {
  PulseRig rig;
  Bytes longframe(200, 0x41);
  rig.send_bytes(longframe);
  CHECK_EQ(rig.board.counters().framing_errors, 1);  // counted once, as it overflows
  rig.send_bytes(frame(kHello, 1, {1}));  // still inside the dropped frame: discarded
  CHECK_EQ(rig.hal.out.length, 0);
  rig.hal.out.clear();
  rig.send_bytes(frame(kHello, 2, {1}));
  CHECK_EQ(frames(rig.hal.out.data, rig.hal.out.length).size(), 1);
  // 65 encoded bytes is the longest frame and is read; 66 overflows.
  FrameReader reader;
  for (int i = 0; i < 65; i++) CHECK_EQ(reader.feed(0x01), FrameReader::kNone);
  CHECK_EQ(reader.feed(0x01), FrameReader::kFramingError);
}

void test_bad_crc_and_length_not_answered() {
  PulseRig rig;
  Bytes f = frame(kHello, 1, {1});
  f[2] ^= 0x40;
  rig.send_bytes(f);
  CHECK_EQ(rig.board.counters().crc_errors, 1);
  CHECK_EQ(rig.hal.out.length, 0);
  // BAD_LENGTH is reserved: a wrong body length is a decode error and is not answered.
  rig.send_bytes(frame(kHello, 2, {1, 2}));
  CHECK_EQ(rig.board.counters().framing_errors, 1);
  // A type the protocol does not have: dropped and counted.
  rig.send_bytes(frame(0x7E, 3));
  CHECK_EQ(rig.board.counters().framing_errors, 2);
  // Too short to hold a CRC.
  rig.send_bytes({0x02, 0x01, 0x00});
  CHECK_EQ(rig.board.counters().framing_errors, 3);
  CHECK_EQ(rig.hal.out.length, 0);
  CHECK_EQ(rig.board.counters().frames_ok, 0);
}

// ------------------------------------------------------------------ handshake and states

void test_boot_sends_ready() {
  HostPulseHal hal;
  PulseBoard board(hal, 50000);
  board.boot();
  CHECK(hal.out.length > 0 && hal.out.data[0] == 0);
  auto f = frames(hal.out.data, hal.out.length);
  CHECK_EQ(f.size(), 1);
  CHECK_EQ(f[0].type, kReady);
  CHECK_EQ(f[0].seq, 0);
  CHECK(f[0].body == (Bytes{kPulseBoard, 1}));
  CHECK(board.state() == State::kBoot);
  CHECK(!hal.enable[0] && !hal.enable[1] && !hal.relay && hal.rate[0] == 0);
}

void test_hello_reply() {
  PulseRig rig;
  Frame f = rig.one(kHello, {1});
  CHECK_EQ(f.type, kHelloReply);
  CHECK_EQ(f.body.size(), 10);
  CHECK_EQ(f.body[0], kPulseBoard);
  CHECK_EQ(f.body[1], 1);
  CHECK_EQ(f.body[2], kFirmwareMajor);
  CHECK_EQ(f.body[5], kStepPulses | kValve | kTransducer | kPressure | kVacuumRelay);
  CHECK_EQ(get_u32(f.body.data() + 6), 50000);
  CHECK(rig.board.state() == State::kIdentified);
  CounterRig counter;
  Frame g = counter.one(kHello, {1});
  CHECK_EQ(g.body[0], kCounterBoard);
  CHECK_EQ(g.body[5], kCountsFeature);
  CHECK_EQ(get_u32(g.body.data() + 6), 0);
}

void test_not_configured_then_armed() {
  PulseRig rig;
  CHECK_EQ(rig.error(kEnable, {3}), kNotConfigured);
  rig.one(kHello, {1});
  CHECK_EQ(rig.error(kSetRates, rates_body(1, 1)), kNotConfigured);
  CHECK_EQ(rig.error(kStream, le32(10000)), kNotConfigured);  // needs ARMED? no: answered
  // any-state requests are answered before CONFIGURE
  CHECK_EQ(rig.one(kPing).type, kAck);
  CHECK_EQ(rig.one(kGetStats).type, kStats);
  CHECK_EQ(rig.one(kReadAnalog).type, kAnalog);
  CHECK_EQ(rig.one(kValveHold).type, kAck);
  const uint16_t status = rig.ack(kConfigure, configure_body(100, 1, -250));
  CHECK(status & kArmed);
  CHECK(rig.board.state() == State::kArmed);
  CHECK_EQ(rig.board.watchdog_ms(), 100);
  CHECK(rig.board.vacuum_safe_on());
  CHECK_EQ(rig.board.valve_null_mv(), -250);
}

// ------------------------------------------------------------------ every error code

void test_error_codes() {
  PulseRig rig;
  rig.arm();
  // 1 UNKNOWN_TYPE: a valid frame whose type is not a request.
  CHECK_EQ(rig.error(kAck, le16(0)), kUnknownType);
  CHECK_EQ(rig.error(kReady, {1, 1}), kUnknownType);
  // 3 OUT_OF_RANGE.
  CHECK_EQ(rig.error(kSetRates, rates_body(50001, 0)), kOutOfRange);
  CHECK_EQ(rig.error(kSetRates, rates_body(0, -50001)), kOutOfRange);
  CHECK_EQ(rig.error(kStream, le32(499)), kOutOfRange);
  CHECK_EQ(rig.error(kStream, le32(1000001)), kOutOfRange);
  CHECK_EQ(rig.error(kConfigure, configure_body(9)), kOutOfRange);
  CHECK_EQ(rig.error(kConfigure, configure_body(10001)), kOutOfRange);
  CHECK_EQ(rig.error(kConfigure, configure_body(100, 2)), kOutOfRange);
  CHECK_EQ(rig.error(kVacuum, {2}), kOutOfRange);
  CHECK_EQ(rig.error(kEnable, {4}), kOutOfRange);
  CHECK_EQ(rig.error(kMoveTo, cat(rates_body(10, 10), le32(0))), kOutOfRange);
  CHECK_EQ(rig.error(kMoveTo, cat(rates_body(10, 10), le32(50001))), kOutOfRange);
  CHECK_EQ(rig.error(kValveVolts, le16(static_cast<uint16_t>(-10001))), kOutOfRange);
  CHECK_EQ(rig.error(kValveSetpoint, le16(10001)), kOutOfRange);
  // The limits themselves are in range.
  CHECK_EQ(rig.one(kSetRates, rates_body(50000, -50000)).type, kAck);
  CHECK_EQ(rig.one(kStream, le32(500)).type, kAck);
  CHECK_EQ(rig.one(kStream, le32(0)).type, kAck);
  // 6 SERVO_FAULT: see test_hlfb_fault and test_estop. 8 WRONG_BOARD.
  CHECK_EQ(rig.error(kReadCounts), kWrongBoard);
  CHECK_EQ(rig.error(kZeroCounts), kWrongBoard);
  CounterRig counter;
  counter.arm();
  for (uint8_t type : {kEnable, kVacuum}) CHECK_EQ(counter.error(type, {0}), kWrongBoard);
  CHECK_EQ(counter.error(kSetRates, rates_body(0, 0)), kWrongBoard);
  CHECK_EQ(counter.error(kReadAnalog), kWrongBoard);
  CHECK_EQ(counter.error(kValveHold), kWrongBoard);
  // 9 BUSY: SET_POSITION during a MOVE_TO.
  rig.ack(kEnable, {3});
  CHECK(rig.ack(kMoveTo, cat(rates_body(5000, -5000), le32(20000))) & kMoving);
  CHECK_EQ(rig.error(kSetPosition, rates_body(0, 0)), kBusy);
  // 5 WATCHDOG_TRIPPED.
  rig.run_for(120000);
  CHECK_EQ(rig.error(kEnable, {3}), kErrWatchdogTripped);
  // 4 NOT_CONFIGURED after a reset.
  rig.board.boot();
  CHECK_EQ(rig.error(kEnable, {3}), kNotConfigured);
}

// ------------------------------------------------------------------ watchdog

void test_watchdog_timing_and_latch() {
  PulseRig rig;
  rig.arm(50);
  rig.ack(kEnable, {3});
  rig.ack(kSetRates, rates_body(1000, -2000));
  CHECK_EQ(rig.hal.rate[0], 1000);
  CHECK_EQ(rig.hal.rate[1], -2000);
  rig.run_for(49900, 100);
  CHECK(rig.board.state() == State::kArmed);
  CHECK(rig.hal.rate[0] != 0);
  rig.run_for(100, 100);  // 50 ms after the last frame
  CHECK(rig.board.state() == State::kTripped);
  CHECK_EQ(rig.hal.rate[0], 0);
  CHECK_EQ(rig.hal.rate[1], 0);
  CHECK(rig.hal.enable[0] && rig.hal.enable[1]);  // the servos hold
  CHECK_EQ(rig.board.counters().watchdog_trips, 1);
  // Latched: motion refused until CONFIGURE; and the rates are gone.
  CHECK_EQ(rig.error(kSetRates, rates_body(10, 10)), kErrWatchdogTripped);
  const uint16_t status = rig.one(kPing).body.size() == 2 ? get_u16(rig.one(kPing).body.data()) : 0;
  CHECK(status & kWatchdogTripped);
  CHECK(!(status & kArmed));
  CHECK(rig.ack(kConfigure, configure_body(50)) & kArmed);
  CHECK(!(rig.ack(kEnable, {3}) & kWatchdogTripped));
  CHECK_EQ(rig.hal.rate[0], 0);
  CHECK_EQ(rig.hal.rate[1], 0);
}

void test_watchdog_fed_by_frames_not_by_garbage() {
  PulseRig rig;
  rig.arm(20);
  for (int i = 0; i < 10; i++) {
    rig.run_for(15000);
    rig.ack(kPing);
  }
  CHECK(rig.board.state() == State::kArmed);
  // A frame that fails its CRC does not feed it.
  rig.run_for(15000);
  Bytes f = frame(kPing, 200);
  f[1] ^= 0x01;
  rig.send_bytes(f);
  rig.run_for(5000);
  CHECK(rig.board.state() == State::kTripped);
}

void test_watchdog_trip_seen_by_late_frame() {
  // No poll between the last frame and a late one: the frame finds the board tripped.
  PulseRig rig;
  rig.arm(10);
  rig.hal.advance(11000);
  CHECK_EQ(rig.error(kSetRates, rates_body(1, 1)), kErrWatchdogTripped);
}

void test_watchdog_vacuum_safe_state_and_valve_hold() {
  PulseRig rig;
  rig.one(kHello, {1});
  rig.ack(kConfigure, configure_body(30, 1, 123));
  rig.ack(kVacuum, {0});
  rig.ack(kValveVolts, le16(4000));
  CHECK_EQ(rig.hal.valve, 4000);
  rig.run_for(31000);
  CHECK(rig.hal.relay);        // the configured safe state: on
  CHECK_EQ(rig.hal.valve, 123);  // volts mode: the null
  // Set-point mode holds at the transducer's reading.
  rig.ack(kConfigure, configure_body(30, 0, 123));
  rig.ack(kValveSetpoint, le16(7000));
  rig.hal.transducer = 6543;
  rig.run_for(31000);
  CHECK(!rig.hal.relay);
  CHECK_EQ(rig.hal.valve, 6543);
}

void test_counter_watchdog_stops_stream() {
  CounterRig rig;
  rig.arm(20);
  rig.ack(kStream, le32(5000));
  rig.run_for(25000);
  CHECK(rig.board.state() == State::kTripped);
  CHECK_EQ(rig.board.stream_period_us(), 0);
  rig.hal.out.clear();
  rig.run_for(50000);
  CHECK_EQ(rig.hal.out.length, 0);
}

// ------------------------------------------------------------------ duplicates

void test_duplicate_request_not_executed_again() {
  CounterRig rig;
  rig.arm();
  rig.hal.count[0].value = 42;
  auto first = rig.request(kZeroCounts, {}, 77);
  CHECK_EQ(rig.hal.count[0].value, 0);
  rig.hal.count[0].value = 5;
  rig.hal.out.clear();
  auto again = rig.request(kZeroCounts, {}, 77);  // a retry: same seq, same type
  CHECK_EQ(rig.hal.count[0].value, 5);             // not executed again
  CHECK_EQ(again.size(), 1);
  CHECK(again[0].body == first[0].body && again[0].seq == 77);
  // Same seq, another type: a new request.
  CHECK_EQ(rig.request(kReadCounts, {}, 77)[0].type, kCounts);
  rig.request(kZeroCounts, {}, 77);
  CHECK_EQ(rig.hal.count[0].value, 0);
  // HELLO starts a session: the old cache never answers.
  rig.hal.count[0].value = 9;
  rig.request(kZeroCounts, {}, 5);
  rig.request(kHello, {1}, 6);
  rig.hal.count[0].value = 9;
  rig.request(kZeroCounts, {}, 5);
  CHECK_EQ(rig.hal.count[0].value, 0);
}

void test_duplicate_error_reply_replayed() {
  PulseRig rig;
  rig.arm();
  auto a = rig.request(kSetRates, rates_body(60000, 0), 9);
  auto b = rig.request(kSetRates, rates_body(60000, 0), 9);
  CHECK_EQ(a.size(), 1);
  CHECK_EQ(b.size(), 1);
  CHECK_EQ(b[0].type, kError);
  CHECK(a[0].body == b[0].body);
  // The stored reply is replayed as it was, even when the status has changed since.
  PulseRig r2;
  r2.arm();
  auto c = r2.request(kEnable, {1}, 3);
  r2.hal.relay = true;
  auto d = r2.request(kEnable, {1}, 3);
  CHECK(c[0].body == d[0].body);
}

// ------------------------------------------------------------------ streaming

void test_stream_period_and_seq() {
  CounterRig rig;
  rig.arm(1000);
  rig.hal.count[0].value = 12;
  rig.hal.count[1].value = -7;
  CHECK(rig.ack(kStream, le32(5000)) & kStreaming);
  rig.hal.out.clear();
  rig.run_for(50000, 100);
  auto samples = frames(rig.hal.out.data, rig.hal.out.length);
  CHECK(samples.size() >= 10 && samples.size() <= 11);
  for (size_t i = 0; i < samples.size(); i++) {
    CHECK_EQ(samples[i].type, kCountsStream);
    CHECK_EQ(samples[i].seq, i);
    CHECK_EQ(get_i32(samples[i].body.data()), 12);
    CHECK_EQ(get_i32(samples[i].body.data() + 4), -7);
  }
  if (samples.size() >= 3) {  // timed by the board's clock, not by when the loop polls
    CHECK_EQ(get_u32(samples[2].body.data() + 10) - get_u32(samples[1].body.data() + 10), 5000);
  }
  rig.ack(kStream, le32(0));
  rig.hal.out.clear();
  rig.run_for(20000);
  CHECK_EQ(rig.hal.out.length, 0);
}

void test_pulse_board_streams_analog() {
  PulseRig rig;
  rig.arm(1000);
  rig.hal.transducer = 2345;
  rig.hal.pressure = 678;
  rig.ack(kStream, le32(10000));
  rig.hal.out.clear();
  rig.run_for(30000);
  auto samples = frames(rig.hal.out.data, rig.hal.out.length);
  CHECK(samples.size() >= 3);
  CHECK_EQ(samples[0].type, kAnalogStream);
  CHECK_EQ(get_u16(samples[0].body.data()), 2345);
  CHECK_EQ(get_u16(samples[0].body.data() + 2), 678);
  CHECK(get_u16(samples[0].body.data() + 4) & kStreaming);
}

// ------------------------------------------------------------------ pulse board commands

void test_rates_need_enable_and_disable_zeroes() {
  PulseRig rig;
  rig.arm(1000);
  rig.ack(kSetRates, rates_body(3000, 4000));
  CHECK_EQ(rig.hal.rate[0], 0);  // not enabled: no pulses
  CHECK_EQ(rig.hal.rate[1], 0);
  rig.ack(kEnable, {3});  // the rates were kept: enabling starts them
  CHECK_EQ(rig.hal.rate[0], 3000);
  CHECK_EQ(rig.hal.rate[1], 4000);
  rig.ack(kEnable, {2});  // pan off: its rate is zeroed
  CHECK_EQ(rig.hal.rate[0], 0);
  CHECK_EQ(rig.hal.rate[1], 4000);
  CHECK(!rig.hal.enable[0] && rig.hal.enable[1]);
  rig.ack(kEnable, {3});
  CHECK_EQ(rig.hal.rate[0], 0);     // it stays zero
  CHECK_EQ(rig.hal.rate[1], 4000);  // tilt kept its rate
}

void test_move_to_ramps_and_arrives() {
  PulseRig rig;
  rig.arm(5000);
  rig.ack(kEnable, {3});
  rig.ack(kSetPosition, rates_body(100, -100));
  CHECK(rig.ack(kMoveTo, cat(rates_body(20100, -3100), le32(30000))) & kMoving);
  int32_t peak = 0;
  uint32_t elapsed = 0;
  while (rig.board.moving() && elapsed < 3000000) {
    rig.run_for(1000, 100);
    elapsed += 1000;
    const int32_t r = rig.hal.rate[0] < 0 ? -rig.hal.rate[0] : rig.hal.rate[0];
    if (r > peak) peak = r;
    // Accelerates at kMoveAccelSps2: after t ms at most 200 sps * t (+ the floor).
    CHECK(static_cast<uint32_t>(r) <= kMoveAccelSps2 / 1000 * (elapsed / 1000 + 1) + kMoveMinSps);
  }
  CHECK(!rig.board.moving());
  CHECK_EQ(rig.hal.pos[0], 20100);
  CHECK_EQ(rig.hal.pos[1], -3100);
  CHECK(peak <= 30000 && peak > 20000);
  // Trapezoid: 20000 steps at 200k steps/s^2 and 30k steps/s take about 0.82 s.
  CHECK(elapsed > 700000 && elapsed < 1000000);
  CHECK(!(rig.ack(kPing) & kMoving));
  rig.ack(kSetPosition, rates_body(0, 0));  // no longer BUSY
}

void test_move_to_cancelled_by_set_rates_and_disable() {
  PulseRig rig;
  rig.arm(5000);
  rig.ack(kEnable, {3});
  rig.ack(kMoveTo, cat(rates_body(100000, 100000), le32(10000)));
  rig.run_for(20000);
  rig.ack(kSetRates, rates_body(0, 0));
  CHECK(!rig.board.moving());
  CHECK_EQ(rig.hal.rate[0], 0);
  rig.ack(kMoveTo, cat(rates_body(100000, 100000), le32(10000)));
  rig.run_for(20000);
  rig.ack(kEnable, {0});
  CHECK(!rig.board.moving());
  CHECK_EQ(rig.hal.rate[0], 0);
  CHECK_EQ(rig.hal.rate[1], 0);
}

void test_hlfb_fault() {
  PulseRig rig;
  rig.arm(5000);
  rig.hal.hlfb[1] = false;  // the tilt servo never asserts
  rig.ack(kEnable, {3});
  rig.ack(kSetRates, rates_body(1000, 1000));
  rig.run_for(50000);  // within the grace time: no fault yet
  CHECK(!(rig.ack(kPing) & kTiltFault));
  rig.run_for(60000);
  const uint16_t status = rig.ack(kPing);
  CHECK(status & kTiltFault);
  CHECK(!(status & kPanFault));
  CHECK_EQ(rig.hal.rate[1], 0);  // no pulses into a dropped-out servo
  CHECK_EQ(rig.error(kSetRates, rates_body(1000, 0)), kServoFault);
  CHECK_EQ(rig.error(kMoveTo, cat(rates_body(1, 1), le32(100))), kServoFault);
  CHECK_EQ(rig.one(kSetRates, rates_body(0, 0)).type, kAck);  // a stop is always accepted
  rig.hal.hlfb[1] = true;
  rig.run_for(2000);
  CHECK(!(rig.ack(kPing) & kTiltFault));
  CHECK_EQ(rig.one(kSetRates, rates_body(10, 10)).type, kAck);
}

void test_estop() {
  PulseRig rig;
  rig.one(kHello, {1});
  rig.ack(kConfigure, configure_body(5000, 0, 0));
  rig.ack(kEnable, {3});
  rig.ack(kVacuum, {1});
  rig.ack(kSetRates, rates_body(-2000, 2000));
  rig.hal.estop = true;
  rig.run_for(1000);  // debounced: not yet
  CHECK(!(rig.ack(kPing) & kEstop));
  rig.run_for(2000);
  const uint16_t status = rig.ack(kPing);
  CHECK(status & kEstop);
  CHECK(!(status & kVacuumOn));
  CHECK_EQ(rig.hal.rate[0], 0);
  CHECK_EQ(rig.hal.rate[1], 0);
  CHECK_EQ(rig.error(kSetRates, rates_body(1, 0)), kServoFault);
  rig.hal.estop = false;
  rig.run_for(1000);
  CHECK(!(rig.ack(kPing) & kEstop));
}

void test_analog_and_stats() {
  PulseRig rig;
  rig.hal.transducer = 9001;
  rig.hal.pressure = 4321;
  rig.hal.now_us = 0xFFFFFF00u;
  Frame f = rig.one(kReadAnalog);
  CHECK_EQ(f.type, kAnalog);
  CHECK_EQ(get_u16(f.body.data()), 9001);
  CHECK_EQ(get_u16(f.body.data() + 2), 4321);
  CHECK_EQ(get_u32(f.body.data() + 6), 0xFFFFFF00u);
  Bytes bad = frame(kPing, 1);
  bad[3] ^= 1;
  rig.send_bytes(bad);
  rig.hal.boots = 3;
  rig.board.boot();
  rig.send_bytes(bad);
  Frame s = rig.one(kGetStats);
  CHECK_EQ(s.type, kStats);
  CHECK_EQ(get_u16(s.body.data() + 2), 2);  // crc errors since power-on
  CHECK_EQ(get_u16(s.body.data() + 8), 3);  // boots
}

void test_counter_counts() {
  CounterRig rig;
  rig.arm();
  for (int i = 0; i < 10; i++) rig.hal.count[0].step(true);
  for (int i = 0; i < 3; i++) rig.hal.count[1].step(false);
  Frame f = rig.one(kReadCounts);
  CHECK_EQ(f.type, kCounts);
  CHECK_EQ(get_i32(f.body.data()), 10);
  CHECK_EQ(get_i32(f.body.data() + 4), -3);
  rig.ack(kZeroCounts);
  f = rig.one(kReadCounts);
  CHECK_EQ(get_i32(f.body.data()), 0);
}

void test_seq_wraps() {
  PulseRig rig;
  rig.arm(5000);
  for (int i = 0; i < 600; i++) {
    auto replies = rig.request(kPing);
    CHECK_EQ(replies.size(), 1);
    if (!replies.empty()) CHECK_EQ(replies[0].seq, rig.seq);
  }
}

void test_fuzz_never_answers_garbage() {
  // Random bytes: every answer is a well-formed frame, and nothing moves.
  PulseRig rig;
  rig.arm(10000);
  uint32_t x = 12345;
  for (int i = 0; i < 200000; i++) {
    x = x * 1103515245u + 12345u;
    rig.board.receive(static_cast<uint8_t>(x >> 16));
  }
  CHECK_EQ(rig.hal.rate[0], 0);
  CHECK_EQ(rig.hal.rate[1], 0);
  rig.send_bytes({0});
  CHECK_EQ(rig.one(kPing).type, kAck);
}

struct Test {
  const char* name;
  void (*fn)();
};

const Test kTests[] = {
    {"crc_vectors", test_crc_vectors},
    {"documented_frame", test_documented_frame},
    {"cobs_edges", test_cobs_edges},
    {"reader_resyncs_after_garbage", test_reader_resyncs_after_garbage},
    {"empty_frames_ignored", test_empty_frames_ignored},
    {"overflow_dropped_until_delimiter", test_overflow_dropped_until_delimiter},
    {"bad_crc_and_length_not_answered", test_bad_crc_and_length_not_answered},
    {"boot_sends_ready", test_boot_sends_ready},
    {"hello_reply", test_hello_reply},
    {"not_configured_then_armed", test_not_configured_then_armed},
    {"error_codes", test_error_codes},
    {"watchdog_timing_and_latch", test_watchdog_timing_and_latch},
    {"watchdog_fed_by_frames_not_by_garbage", test_watchdog_fed_by_frames_not_by_garbage},
    {"watchdog_trip_seen_by_late_frame", test_watchdog_trip_seen_by_late_frame},
    {"watchdog_vacuum_safe_state_and_valve_hold", test_watchdog_vacuum_safe_state_and_valve_hold},
    {"counter_watchdog_stops_stream", test_counter_watchdog_stops_stream},
    {"duplicate_request_not_executed_again", test_duplicate_request_not_executed_again},
    {"duplicate_error_reply_replayed", test_duplicate_error_reply_replayed},
    {"stream_period_and_seq", test_stream_period_and_seq},
    {"pulse_board_streams_analog", test_pulse_board_streams_analog},
    {"rates_need_enable_and_disable_zeroes", test_rates_need_enable_and_disable_zeroes},
    {"move_to_ramps_and_arrives", test_move_to_ramps_and_arrives},
    {"move_to_cancelled_by_set_rates_and_disable", test_move_to_cancelled_by_set_rates_and_disable},
    {"hlfb_fault", test_hlfb_fault},
    {"estop", test_estop},
    {"analog_and_stats", test_analog_and_stats},
    {"counter_counts", test_counter_counts},
    {"seq_wraps", test_seq_wraps},
    {"fuzz_never_answers_garbage", test_fuzz_never_answers_garbage},
};

}  // namespace

int main() {
  for (const Test& t : kTests) {
    g_test = t.name;
    g_ok = true;
    t.fn();
    if (g_ok) {
      g_passed++;
    } else {
      g_failed++;
    }
  }
  printf("firmware core: %d passed, %d failed\n", g_passed, g_failed);
  return g_failed == 0 ? 0 : 1;
}
