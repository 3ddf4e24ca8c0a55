#include "board.h"

namespace fw {

namespace {

bool any_state(uint8_t type) {
  switch (type) {
    case kHello: case kConfigure: case kPing: case kGetStats: case kReadAnalog:
    case kReadCounts: case kValveHold:
      return true;
    default:
      return false;
  }
}

uint16_t sat_inc(uint16_t v) { return v == 0xFFFF ? v : static_cast<uint16_t>(v + 1); }

}  // namespace

void Board::boot() {
  counters_.boots = hal_.boot_count();
  state_ = State::kBoot;
  watchdog_ms_ = 0;
  vacuum_safe_on_ = false;
  valve_null_mv_ = 0;
  stream_period_us_ = 0;
  stream_seq_ = 0;
  cache_valid_ = false;
  reader_.clear();
  last_tick_us_ = hal_.micros();
  power_on();
  const uint8_t zero = 0;
  hal_.write(&zero, 1);
  const uint8_t body[2] = {static_cast<uint8_t>(kind_), kProtocolVersion};
  send(kReady, 0, body, 2, false);
}

void Board::receive(uint8_t byte) {
  switch (reader_.feed(byte)) {
    case FrameReader::kFrame:
      on_packet(reader_.packet());
      break;
    case FrameReader::kCrcError:
      counters_.crc_errors = sat_inc(counters_.crc_errors);
      break;
    case FrameReader::kFramingError:
      counters_.framing_errors = sat_inc(counters_.framing_errors);
      break;
    case FrameReader::kNone:
      break;
  }
}

void Board::poll() {
  const uint32_t now = hal_.micros();
  check_watchdog(now);
  while (now - last_tick_us_ >= 1000) {
    last_tick_us_ += 1000;
    tick_ms();
  }
  if (stream_period_us_ != 0 && static_cast<int32_t>(now - next_sample_us_) >= 0) {
    uint8_t body[16];
    const uint8_t n = sample(body);
    send(stream_type(), stream_seq_++, body, n, false);
    next_sample_us_ += stream_period_us_;
    if (static_cast<int32_t>(next_sample_us_ - now) < 0) next_sample_us_ = now + stream_period_us_;
  }
  hal_.led(state_ == State::kArmed ? true
           : state_ == State::kTripped ? ((now >> 17) & 1) != 0  // blinks at ~4 Hz
                                       : ((now >> 20) & 1) != 0);  // slow blink, ~0.5 Hz
}

uint16_t Board::status() {
  uint16_t s = outputs();
  if (state_ == State::kArmed) s |= kArmed;
  if (state_ == State::kTripped) s |= kWatchdogTripped;
  if (stream_period_us_ != 0) s |= kStreaming;
  return s;
}

void Board::ack(Reply& r) {
  r.type = kAck;
  r.length = 2;
  put_u16(r.body, status());
}

void Board::check_watchdog(uint32_t now) {
  if (state_ == State::kArmed && now - last_frame_us_ >= static_cast<uint32_t>(watchdog_ms_) * 1000u) {
    trip();
  }
}

void Board::trip() {
  state_ = State::kTripped;
  stream_period_us_ = 0;
  counters_.watchdog_trips = sat_inc(counters_.watchdog_trips);
  go_safe();
}

void Board::on_packet(const Packet& p) {
  if (!is_request(p.type)) {
    uint8_t body[4] = {kUnknownType, p.type, 0, 0};
    put_u16(body + 2, status());
    send(kError, p.seq, body, 4, false);
    return;
  }
  counters_.frames_ok = sat_inc(counters_.frames_ok);
  const uint32_t now = hal_.micros();
  check_watchdog(now);  // it expired before this frame even if no poll has looked since
  last_frame_us_ = now;
  if (p.type == kHello) {
    cache_valid_ = false;  // a new session: never answer its seqs from the old one's cache
  } else if (cache_valid_ && cache_seq_ == p.seq && cache_type_ == p.type) {
    hal_.write(cache_, cache_length_);
    return;
  }
  Reply r{};
  const uint8_t error = dispatch(p, r);
  if (error != 0) {
    r.type = kError;
    r.length = 4;
    r.body[0] = error;
    r.body[1] = p.type;
    put_u16(r.body + 2, status());
  }
  cache_seq_ = p.seq;
  cache_type_ = p.type;
  send(r.type, p.seq, r.body, r.length, true);
}

uint8_t Board::dispatch(const Packet& p, Reply& r) {
  if (!any_state(p.type)) {
    if (state_ == State::kTripped) return kErrWatchdogTripped;
    if (state_ != State::kArmed) return kNotConfigured;
  }
  switch (p.type) {
    case kHello:
      if (state_ == State::kBoot) state_ = State::kIdentified;
      r.type = kHelloReply;
      r.length = 10;
      r.body[0] = kind_;
      r.body[1] = kProtocolVersion;
      r.body[2] = kFirmwareMajor;
      r.body[3] = kFirmwareMinor;
      r.body[4] = kFirmwarePatch;
      r.body[5] = features_;
      put_u32(r.body + 6, max_step_rate_);
      return 0;
    case kConfigure: {
      const uint16_t ms = get_u16(p.body);
      const uint8_t safe = p.body[2];
      if (ms < kMinWatchdogMs || ms > kMaxWatchdogMs || safe > 1) return kOutOfRange;
      watchdog_ms_ = ms;
      vacuum_safe_on_ = safe != 0;
      valve_null_mv_ = get_i16(p.body + 3);
      state_ = State::kArmed;
      on_configure();
      ack(r);
      return 0;
    }
    case kPing:
      ack(r);
      return 0;
    case kGetStats:
      r.type = kStats;
      r.length = 10;
      put_u16(r.body, counters_.frames_ok);
      put_u16(r.body + 2, counters_.crc_errors);
      put_u16(r.body + 4, counters_.framing_errors);
      put_u16(r.body + 6, counters_.watchdog_trips);
      put_u16(r.body + 8, counters_.boots);
      return 0;
    case kStream: {
      const uint32_t period = get_u32(p.body);
      if (period != 0 && (period < kMinStreamPeriodUs || period > kMaxStreamPeriodUs)) {
        return kOutOfRange;
      }
      stream_period_us_ = period;
      next_sample_us_ = hal_.micros();
      ack(r);
      return 0;
    }
    default:
      return handle(p, r);
  }
}

void Board::send(uint8_t type, uint8_t seq, const uint8_t* body, uint8_t n, bool cache) {
  if (cache) {
    cache_length_ = static_cast<uint8_t>(encode_frame(type, seq, body, n, cache_));
    cache_valid_ = true;
    hal_.write(cache_, cache_length_);
    return;
  }
  uint8_t frame[kMaxEncoded + 1];
  const uint8_t length = static_cast<uint8_t>(encode_frame(type, seq, body, n, frame));
  hal_.write(frame, length);
}

}  // namespace fw
