// The counter board on a Teensy 3.6 (MK66FX1M0, 180 MHz), Teensyduino: the hardware layer
// under the portable core. Each axis's step line interrupts on its rising edge; the handler
// reads the direction line (set >= 5 us before the edge by the pulse board) and counts.
// docs/firmware.md says how to build and flash it.
#include <Arduino.h>

#include "counter_board.h"

namespace {

constexpr uint8_t kPanStepPin = 2;
constexpr uint8_t kPanDirPin = 3;
constexpr uint8_t kTiltStepPin = 4;
constexpr uint8_t kTiltDirPin = 5;
constexpr uint8_t kLedPin = 13;

fw::StepCount g_count[2];

void pan_step() { g_count[fw::kPanAxis].step(digitalReadFast(kPanDirPin)); }
void tilt_step() { g_count[fw::kTiltAxis].step(digitalReadFast(kTiltDirPin)); }

class TeensyHal final : public fw::CounterHal {
 public:
  uint32_t micros() override { return ::micros(); }
  void write(const uint8_t* data, uint8_t n) override { Serial.write(data, n); }
  uint16_t boot_count() override { return 1; }  // its counters live in RAM: every boot is a power-on
  void led(bool on) override { digitalWriteFast(kLedPin, on ? HIGH : LOW); }
  void read_counts(int32_t& pan, int32_t& tilt) override {
    noInterrupts();
    pan = g_count[fw::kPanAxis].value;
    tilt = g_count[fw::kTiltAxis].value;
    interrupts();
  }
  void zero_counts() override {
    noInterrupts();
    g_count[fw::kPanAxis].value = 0;
    g_count[fw::kTiltAxis].value = 0;
    interrupts();
  }
};

TeensyHal g_hal;
fw::CounterBoard g_board(g_hal);

}  // namespace

void setup() {
  pinMode(kPanStepPin, INPUT);
  pinMode(kPanDirPin, INPUT);
  pinMode(kTiltStepPin, INPUT);
  pinMode(kTiltDirPin, INPUT);
  pinMode(kLedPin, OUTPUT);
  attachInterrupt(digitalPinToInterrupt(kPanStepPin), pan_step, RISING);
  attachInterrupt(digitalPinToInterrupt(kTiltStepPin), tilt_step, RISING);
  Serial.begin(115200);  // native USB: the rate is ignored
  g_board.boot();
}

void loop() {
  while (Serial.available() > 0) g_board.receive(static_cast<uint8_t>(Serial.read()));
  g_board.poll();
}
