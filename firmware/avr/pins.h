// The Uno's pin map (docs/firmware.md has the wiring). Port, bit, Arduino pin name.
#pragma once

#include <avr/io.h>

// Port D: the two ClearPath step/direction/enable triples (D2-D7). D0/D1 are the UART.
#define PAN_STEP_BIT PD2    // D2
#define PAN_DIR_BIT PD3     // D3
#define PAN_ENABLE_BIT PD4  // D4
#define TILT_STEP_BIT PD5   // D5
#define TILT_DIR_BIT PD6    // D6
#define TILT_ENABLE_BIT PD7 // D7
// Port B: HLFB inputs (pull-ups; low = asserted), the valve DAC (MCP4921, bit-banged SPI), the LED.
#define PAN_HLFB_BIT PB0    // D8
#define TILT_HLFB_BIT PB1   // D9
#define DAC_CS_BIT PB2      // D10
#define DAC_SDI_BIT PB3     // D11
#define DAC_SCK_BIT PB4     // D12
#define LED_BIT PB5         // D13, the Uno's "L" LED
// Port C: analog inputs, the vacuum relay, the e-stop loop (pull-up; high = open).
#define BTL6_ADC 0          // A0, through a 10 V -> 5 V divider
#define PRESSURE_ADC 1      // A1, 0-5 V
#define VACUUM_BIT PC2      // A2, relay driver (high = energised)
#define ESTOP_BIT PC3       // A3
