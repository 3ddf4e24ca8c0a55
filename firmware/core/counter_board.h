// The counter board (the Teensy): counts the step pulses per axis (step/direction), and the
// count stream.
#pragma once

#include "board.h"

namespace fw {

constexpr uint8_t kPanAxis = 0;
constexpr uint8_t kTiltAxis = 1;

class CounterHal : public Hal {
 public:
  virtual void read_counts(int32_t& pan, int32_t& tilt) = 0;  // one consistent snapshot
  virtual void zero_counts() = 0;

 protected:
  ~CounterHal() = default;
};

// The count of one axis, kept by the step interrupt: +1 per step edge with the direction line
// high, -1 with it low.
struct StepCount {
  volatile int32_t value = 0;
  void step(bool forward) { value = value + (forward ? 1 : -1); }
};

class CounterBoard final : public Board {
 public:
  explicit CounterBoard(CounterHal& hal) : Board(hal, kCounterBoard, kCountsFeature, 0), io_(hal) {}

 private:
  void power_on() override { io_.zero_counts(); }
  void go_safe() override {}
  uint8_t handle(const Packet& p, Reply& r) override;
  uint16_t outputs() override { return 0; }
  uint8_t sample(uint8_t* body) override;
  uint8_t stream_type() const override { return kCountsStream; }
  void tick_ms() override {}

  CounterHal& io_;
};

}  // namespace fw
