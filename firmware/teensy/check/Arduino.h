// Declarations of the Teensyduino API that firmware/teensy/counter_board.cpp uses, with
// Teensyduino's signatures, so arm-none-eabi-gcc can compile that layer for the Cortex-M4F
// here (Teensyduino is not packaged). Not linked: the image is built with Teensyduino.
#pragma once

#include <stddef.h>
#include <stdint.h>

#define HIGH 1
#define LOW 0
#define INPUT 0
#define OUTPUT 1
#define RISING 3

extern "C" {
uint32_t micros(void);
void pinMode(uint8_t pin, uint8_t mode);
void attachInterrupt(uint8_t pin, void (*function)(void), int mode);
uint8_t digitalReadFast(uint8_t pin);
void digitalWriteFast(uint8_t pin, uint8_t value);
}

#define noInterrupts() __asm__ volatile("cpsid i" ::: "memory")
#define interrupts() __asm__ volatile("cpsie i" ::: "memory")
#define digitalPinToInterrupt(p) (p)

class usb_serial_class {
 public:
  void begin(long baud);
  int available();
  int read();
  size_t write(const uint8_t* buffer, size_t size);
};
extern usb_serial_class Serial;
