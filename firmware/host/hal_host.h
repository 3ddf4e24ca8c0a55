// The hardware layer for the host: a clock the caller sets, the bytes written kept in a
// buffer, and (pulse board) step generators integrated in software. Used by the unit tests and
// by the firmware-in-the-loop harness (the counter board behind a pseudo-terminal).
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "../core/counter_board.h"
#include "../core/pulse_board.h"

namespace fw {

class HostOut {
 public:
  uint8_t data[4096];
  size_t length = 0;
  void append(const uint8_t* p, uint8_t n) {
    for (uint8_t i = 0; i < n && length < sizeof data; i++) data[length++] = p[i];
  }
  void clear() { length = 0; }
};

class HostPulseHal final : public PulseHal {
 public:
  uint32_t now_us = 0;
  HostOut out;
  uint16_t boots = 1;
  bool led_on = false;
  bool enable[2] = {false, false};
  int32_t rate[2] = {0, 0};
  bool stop_at[2] = {false, false};
  int32_t target[2] = {0, 0};
  int32_t pos[2] = {0, 0};
  double phase[2] = {0, 0};
  bool hlfb[2] = {true, true};
  bool estop = false;
  int16_t valve = 0;
  uint16_t transducer = 5000;
  uint16_t pressure = 500;
  bool relay = false;
  unsigned run_calls = 0;

  uint32_t micros() override { return now_us; }
  void write(const uint8_t* data, uint8_t n) override { out.append(data, n); }
  uint16_t boot_count() override { return boots; }
  void led(bool on) override { led_on = on; }
  void set_enable(uint8_t axis, bool on) override { enable[axis] = on; }
  void run(uint8_t axis, int32_t r, bool stop, int32_t t) override {
    rate[axis] = r;
    stop_at[axis] = stop;
    target[axis] = t;
    run_calls++;
  }
  int32_t position(uint8_t axis) override { return pos[axis]; }
  void set_position(uint8_t axis, int32_t counts) override { pos[axis] = counts; }
  bool hlfb_asserted(uint8_t axis) override { return hlfb[axis]; }
  bool estop_open() override { return estop; }
  void valve_mv(int16_t mv) override { valve = mv; }
  uint16_t transducer_mv() override { return transducer; }
  uint16_t pressure_mv() override { return pressure; }
  void vacuum(bool on) override { relay = on; }
  bool vacuum_on() override { return relay; }

  // Time passes: the pulses of `us` microseconds at the present rates.
  void advance(uint32_t us) {
    now_us += us;
    for (uint8_t axis = 0; axis < 2; axis++) {
      if (rate[axis] == 0) continue;
      phase[axis] += rate[axis] * (us / 1e6);
      while (phase[axis] >= 1.0 || phase[axis] <= -1.0) {
        const int32_t step = phase[axis] > 0 ? 1 : -1;
        phase[axis] -= step;
        pos[axis] += step;
        if (stop_at[axis] && pos[axis] == target[axis]) {
          rate[axis] = 0;
          phase[axis] = 0;
          break;
        }
      }
    }
  }
};

class HostCounterHal final : public CounterHal {
 public:
  uint32_t now_us = 0;
  HostOut out;
  uint16_t boots = 1;
  StepCount count[2];

  uint32_t micros() override { return now_us; }
  void write(const uint8_t* data, uint8_t n) override { out.append(data, n); }
  uint16_t boot_count() override { return boots; }
  void led(bool) override {}
  void read_counts(int32_t& pan, int32_t& tilt) override {
    pan = count[0].value;
    tilt = count[1].value;
  }
  void zero_counts() override {
    count[0].value = 0;
    count[1].value = 0;
  }
};

}  // namespace fw
