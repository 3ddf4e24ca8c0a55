#include "pulse_board.h"

namespace fw {

namespace {
int32_t iabs(int32_t v) { return v < 0 ? -v : v; }
}  // namespace

void PulseBoard::power_on() {
  enabled_ = 0;
  for (uint8_t axis = 0; axis < 2; axis++) {
    rate_[axis] = 0;
    moving_[axis] = false;
    ramp_[axis] = 0;
    fault_[axis] = false;
    enabled_ms_[axis] = 0;
    hlfb_off_ms_[axis] = 0;
    io_.run(axis, 0, false, 0);
    io_.set_enable(axis, false);
    io_.set_position(axis, 0);
  }
  estop_ = false;
  estop_ms_ = 0;
  volts_mode_ = false;
  hold_valve();
  io_.vacuum(false);
}

void PulseBoard::go_safe() {
  // Stopped means stopped: the rates are gone, not only the pulses; the enables stay on.
  stop_axis(kPan);
  stop_axis(kTilt);
  hold_valve();
  io_.vacuum(vacuum_safe_on());
}

void PulseBoard::stop_axis(uint8_t axis) {
  rate_[axis] = 0;
  moving_[axis] = false;
  ramp_[axis] = 0;
  io_.run(axis, 0, false, 0);
}

void PulseBoard::apply(uint8_t axis) {
  if (moving_[axis]) return;
  io_.run(axis, enabled(axis) ? rate_[axis] : 0, false, 0);
}

void PulseBoard::hold_valve() {
  if (volts_mode_) {
    io_.valve_mv(valve_null_mv());
  } else {
    const uint16_t here = io_.transducer_mv();
    io_.valve_mv(static_cast<int16_t>(here > static_cast<uint16_t>(kValveMaxMv) ? kValveMaxMv
                                                                                 : here));
  }
}

bool PulseBoard::faulted() const {
  return estop_ || (enabled(kPan) && fault_[kPan]) || (enabled(kTilt) && fault_[kTilt]);
}

uint16_t PulseBoard::outputs() {
  uint16_t s = 0;
  if (enabled(kPan)) s |= kPanEnabled;
  if (enabled(kTilt)) s |= kTiltEnabled;
  if (fault_[kPan]) s |= kPanFault;
  if (fault_[kTilt]) s |= kTiltFault;
  if (moving()) s |= kMoving;
  if (io_.vacuum_on()) s |= kVacuumOn;
  if (estop_) s |= kEstop;
  return s;
}

uint8_t PulseBoard::analog(uint8_t* body) {
  put_u16(body, io_.transducer_mv());
  put_u16(body + 2, io_.pressure_mv());
  put_u16(body + 4, status());
  put_u32(body + 6, hal_.micros());
  return 10;
}

uint8_t PulseBoard::sample(uint8_t* body) { return analog(body); }

uint8_t PulseBoard::handle(const Packet& p, Reply& r) {
  switch (p.type) {
    case kEnable: {
      const uint8_t mask = p.body[0];
      if (mask & ~0x03) return kOutOfRange;
      enabled_ = mask;
      for (uint8_t axis = 0; axis < 2; axis++) {
        io_.set_enable(axis, enabled(axis));
        if (!enabled(axis)) {
          stop_axis(axis);  // disabling zeroes its rate and cancels its part of a MOVE_TO
          enabled_ms_[axis] = 0;
          hlfb_off_ms_[axis] = 0;
          fault_[axis] = false;
        } else {
          apply(axis);
        }
      }
      break;
    }
    case kSetRates: {
      const int32_t pan = get_i32(p.body);
      const int32_t tilt = get_i32(p.body + 4);
      if (static_cast<uint32_t>(iabs(pan)) > ceiling_ ||
          static_cast<uint32_t>(iabs(tilt)) > ceiling_) {
        return kOutOfRange;
      }
      if ((pan != 0 || tilt != 0) && faulted()) return kServoFault;
      for (uint8_t axis = 0; axis < 2; axis++) {
        moving_[axis] = false;  // cancels a MOVE_TO
        ramp_[axis] = 0;
        rate_[axis] = axis == kPan ? pan : tilt;
        apply(axis);
      }
      break;
    }
    case kMoveTo: {
      const uint32_t max_sps = get_u32(p.body + 8);
      if (max_sps == 0 || max_sps > ceiling_) return kOutOfRange;
      if (faulted()) return kServoFault;
      move_max_ = max_sps;
      for (uint8_t axis = 0; axis < 2; axis++) {
        const int32_t before = enabled(axis) ? rate_[axis] : 0;
        rate_[axis] = 0;
        const int32_t target = get_i32(p.body + 4 * axis);
        if (!enabled(axis) || io_.position(axis) == target) {  // a disabled axis stays
          stop_axis(axis);
          continue;
        }
        // From the pulses it makes now: a MOVE_TO during a SET_RATES motion ramps on from it.
        if (!moving_[axis]) ramp_[axis] = before;
        target_[axis] = target;
        moving_[axis] = true;
        ramp(axis);
      }
      break;
    }
    case kSetPosition:
      if (moving()) return kBusy;
      io_.set_position(kPan, get_i32(p.body));
      io_.set_position(kTilt, get_i32(p.body + 4));
      break;
    case kValveSetpoint: {
      const uint16_t mv = get_u16(p.body);
      if (mv > static_cast<uint16_t>(kValveMaxMv)) return kOutOfRange;
      volts_mode_ = false;
      io_.valve_mv(static_cast<int16_t>(mv));
      break;
    }
    case kValveVolts: {
      const int16_t mv = get_i16(p.body);
      if (mv < kValveMinMv || mv > kValveMaxMv) return kOutOfRange;
      volts_mode_ = true;
      io_.valve_mv(mv);
      break;
    }
    case kValveHold:
      hold_valve();
      break;
    case kVacuum:
      if (p.body[0] > 1) return kOutOfRange;
      io_.vacuum(p.body[0] != 0);
      break;
    case kReadAnalog:
      r.type = kAnalog;
      r.length = analog(r.body);
      return 0;
    default:
      return kWrongBoard;
  }
  ack(r);
  return 0;
}

void PulseBoard::ramp(uint8_t axis) {
  const int32_t remaining = target_[axis] - io_.position(axis);
  if (remaining == 0) {
    moving_[axis] = false;
    ramp_[axis] = 0;
    io_.run(axis, 0, false, 0);
    return;
  }
  const int32_t dir = remaining > 0 ? 1 : -1;
  const int32_t dv = static_cast<int32_t>(kMoveAccelSps2 / 1000);
  int32_t v = ramp_[axis];
  const uint32_t speed = static_cast<uint32_t>(iabs(v));
  if (v * dir < 0) {
    v += dir * dv;  // moving away: brake first
  } else if ((speed * speed) / (2 * kMoveAccelSps2) >= static_cast<uint32_t>(iabs(remaining))) {
    v -= dir * dv;  // braking distance reached
  } else {
    v += dir * dv;
  }
  if (static_cast<uint32_t>(iabs(v)) > move_max_) v = dir * static_cast<int32_t>(move_max_);
  const int32_t floor = static_cast<int32_t>(kMoveMinSps < move_max_ ? kMoveMinSps : move_max_);
  if (v * dir >= 0 && iabs(v) < floor) v = dir * floor;
  ramp_[axis] = v;
  io_.run(axis, v, v * dir > 0, target_[axis]);
}

void PulseBoard::tick_ms() {
  for (uint8_t axis = 0; axis < 2; axis++) {
    if (enabled(axis)) {
      if (enabled_ms_[axis] < kHlfbGraceMs) enabled_ms_[axis]++;
      if (io_.hlfb_asserted(axis)) {
        hlfb_off_ms_[axis] = 0;
        fault_[axis] = false;
      } else if (hlfb_off_ms_[axis] < kHlfbDebounceMs) {
        hlfb_off_ms_[axis]++;
      }
      if (!fault_[axis] && enabled_ms_[axis] >= kHlfbGraceMs &&
          hlfb_off_ms_[axis] >= kHlfbDebounceMs) {
        fault_[axis] = true;
        stop_axis(axis);  // the servo has dropped out: no pulses into it
      }
    }
    if (moving_[axis]) ramp(axis);
  }
  if (io_.estop_open()) {
    if (estop_ms_ < kEstopDebounceMs) estop_ms_++;
    if (!estop_ && estop_ms_ >= kEstopDebounceMs) {
      estop_ = true;
      stop_axis(kPan);
      stop_axis(kTilt);
      hold_valve();
      io_.vacuum(vacuum_safe_on());
    }
  } else {
    estop_ms_ = 0;
    estop_ = false;
  }
}

}  // namespace fw
