// The board: docs/protocol.md sections 3-7 (request and reply, the duplicate cache, the
// handshake, the states and the latched watchdog, streaming, errors) over a hardware layer.
// Portable C++17: no allocation, no exceptions, no library beyond <stdint.h>.
#pragma once

#include "protocol.h"

namespace fw {

constexpr uint8_t kFirmwareMajor = 1;
constexpr uint8_t kFirmwareMinor = 0;
constexpr uint8_t kFirmwarePatch = 0;

constexpr uint32_t kMinStreamPeriodUs = 500;
constexpr uint32_t kMaxStreamPeriodUs = 1000000;
constexpr uint16_t kMinWatchdogMs = 10;
constexpr uint16_t kMaxWatchdogMs = 10000;

// What every target provides.
class Hal {
 public:
  virtual uint32_t micros() = 0;                           // wraps every 71.6 min
  virtual void write(const uint8_t* data, uint8_t n) = 0;  // bytes to the host
  virtual uint16_t boot_count() = 0;                        // resets seen, this one included
  virtual void led(bool on) = 0;                            // the status LED

 protected:
  ~Hal() = default;
};

enum class State : uint8_t { kBoot, kIdentified, kArmed, kTripped };

struct Counters {
  uint16_t frames_ok = 0;
  uint16_t crc_errors = 0;
  uint16_t framing_errors = 0;
  uint16_t watchdog_trips = 0;
  uint16_t boots = 0;
};

class Board {
 public:
  // Power-on or reset: safe outputs, state BOOT, a lone 0x00 and READY to the host.
  void boot();
  // Bytes from the host, one at a time (from the main loop, never from an interrupt).
  void receive(uint8_t byte);
  // The main loop: at least every millisecond (watchdog, streams, the board's own tick).
  void poll();

  State state() const { return state_; }
  uint16_t status();
  const Counters& counters() const { return counters_; }
  uint16_t watchdog_ms() const { return watchdog_ms_; }
  uint32_t stream_period_us() const { return stream_period_us_; }
  bool vacuum_safe_on() const { return vacuum_safe_on_; }
  int16_t valve_null_mv() const { return valve_null_mv_; }

 protected:
  Board(Hal& hal, BoardKind kind, uint8_t features, uint32_t max_step_rate)
      : hal_(hal), kind_(kind), features_(features), max_step_rate_(max_step_rate) {}
  ~Board() = default;

  // A reply under construction: the board's handlers fill `body` and set `type` and `length`,
  // or return an error code.
  struct Reply {
    uint8_t type;
    uint8_t length;
    uint8_t body[16];
  };

  virtual void power_on() = 0;                           // the outputs at boot
  virtual void go_safe() = 0;                            // the watchdog's action
  virtual uint8_t handle(const Packet& p, Reply& r) = 0; // 0, or an ErrorCode
  virtual uint16_t outputs() = 0;                        // the board's status bits
  virtual uint8_t sample(uint8_t* body) = 0;             // a stream sample; its body length
  virtual uint8_t stream_type() const = 0;
  virtual void tick_ms() = 0;                            // once per millisecond
  virtual void on_configure() {}

  void ack(Reply& r);
  bool armed() const { return state_ == State::kArmed; }

  Hal& hal_;

 private:
  void on_packet(const Packet& p);
  uint8_t dispatch(const Packet& p, Reply& r);
  void send(uint8_t type, uint8_t seq, const uint8_t* body, uint8_t n, bool cache);
  void check_watchdog(uint32_t now);
  void trip();

  const BoardKind kind_;
  const uint8_t features_;
  const uint32_t max_step_rate_;
  FrameReader reader_;
  Counters counters_;
  State state_ = State::kBoot;
  uint16_t watchdog_ms_ = 0;
  bool vacuum_safe_on_ = false;
  int16_t valve_null_mv_ = 0;
  uint32_t last_frame_us_ = 0;
  uint32_t stream_period_us_ = 0;
  uint32_t next_sample_us_ = 0;
  uint32_t last_tick_us_ = 0;
  uint8_t stream_seq_ = 0;
  // The duplicate cache: the last request's (seq, type) and its reply, on the line.
  bool cache_valid_ = false;
  uint8_t cache_seq_ = 0;
  uint8_t cache_type_ = 0;
  uint8_t cache_length_ = 0;
  uint8_t cache_[kMaxEncoded + 1];
};

}  // namespace fw
