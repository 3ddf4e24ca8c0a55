// The pulse board (the Uno): step pulses and enables for pan and tilt, the HLFB fault inputs,
// the e-stop input, the S2 valve command, the BTL6 and pressure inputs, the vacuum relay.
#pragma once

#include "board.h"

namespace fw {

constexpr uint8_t kPan = 0;
constexpr uint8_t kTilt = 1;

// MOVE_TO's ramp (position mode): trapezoidal, this acceleration, never slower than the floor
// (so a move always finishes), updated every millisecond.
constexpr uint32_t kMoveAccelSps2 = 200000;
constexpr uint32_t kMoveMinSps = 200;
// An enabled ClearPath asserts HLFB within this long; after it, HLFB deasserted for the
// debounce time is a fault of that axis.
constexpr uint16_t kHlfbGraceMs = 100;
constexpr uint8_t kHlfbDebounceMs = 3;
constexpr uint8_t kEstopDebounceMs = 2;
// The S2 command's range: the DAC stage gives -10 V to +10 V.
constexpr int16_t kValveMinMv = -10000;
constexpr int16_t kValveMaxMv = 10000;

class PulseHal : public Hal {
 public:
  virtual void set_enable(uint8_t axis, bool on) = 0;
  // Pulses at `rate_sps` (signed: the direction line; 0: none). With `stop_at`, the pulses
  // stop by themselves when the step register reaches `target` (MOVE_TO). The rate produced
  // is the nearest the timer can make (see docs/firmware.md).
  virtual void run(uint8_t axis, int32_t rate_sps, bool stop_at, int32_t target) = 0;
  virtual int32_t position(uint8_t axis) = 0;  // the step register
  virtual void set_position(uint8_t axis, int32_t counts) = 0;
  virtual bool hlfb_asserted(uint8_t axis) = 0;
  virtual bool estop_open() = 0;
  virtual void valve_mv(int16_t mv) = 0;  // the S2 command voltage
  virtual uint16_t transducer_mv() = 0;   // at the connector
  virtual uint16_t pressure_mv() = 0;
  virtual void vacuum(bool on) = 0;
  virtual bool vacuum_on() = 0;

 protected:
  ~PulseHal() = default;
};

class PulseBoard final : public Board {
 public:
  PulseBoard(PulseHal& hal, uint32_t max_step_rate)
      : Board(hal, kPulseBoard,
              kStepPulses | kValve | kTransducer | kPressure | kVacuumRelay, max_step_rate),
        io_(hal),
        ceiling_(max_step_rate) {}

  int32_t rate(uint8_t axis) const { return rate_[axis]; }
  bool moving() const { return moving_[0] || moving_[1]; }

 private:
  void power_on() override;
  void go_safe() override;
  uint8_t handle(const Packet& p, Reply& r) override;
  uint16_t outputs() override;
  uint8_t sample(uint8_t* body) override;
  uint8_t stream_type() const override { return kAnalogStream; }
  void tick_ms() override;

  bool enabled(uint8_t axis) const { return (enabled_ >> axis) & 1; }
  bool faulted() const;
  void apply(uint8_t axis);
  void stop_axis(uint8_t axis);
  void hold_valve();
  void ramp(uint8_t axis);
  uint8_t analog(uint8_t* body);

  PulseHal& io_;
  const uint32_t ceiling_;
  uint8_t enabled_ = 0;
  int32_t rate_[2] = {0, 0};
  bool moving_[2] = {false, false};
  int32_t target_[2] = {0, 0};
  int32_t ramp_[2] = {0, 0};
  uint32_t move_max_ = 0;
  uint16_t enabled_ms_[2] = {0, 0};
  uint8_t hlfb_off_ms_[2] = {0, 0};
  bool fault_[2] = {false, false};
  uint8_t estop_ms_ = 0;
  bool estop_ = false;
  bool volts_mode_ = false;  // the last valve command was VALVE_VOLTS
};

}  // namespace fw
