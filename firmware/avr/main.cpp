// The pulse board on an Arduino Uno (ATmega328P, 16 MHz): the hardware layer under the
// portable core. Timers:
//   Timer0 (8-bit)  CTC at 1 kHz: the millisecond tick and micros() (4 us resolution);
//   Timer1 (16-bit) CTC: pan's step period, prescaler 1/8/64/256/1024;
//   Timer2 (8-bit)  CTC: tilt's step period, prescaler 1..1024 and a software postscaler
//                   below 61 Hz.
// Each compare interrupt makes one step pulse (~2 us high) and counts it in the axis's step
// register; the period is the timer's, so the rate does not drift with interrupt latency.
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

#include "../core/pulse_board.h"
#include "pins.h"

#ifndef BAUD
#define BAUD 115200UL
#endif

// The fastest rate the board accepts, steps/s per axis (docs/firmware.md: measured under
// simavr with both axes at this rate and the link busy).
#ifndef MAX_STEP_RATE
#define MAX_STEP_RATE 50000UL
#endif

extern "C" void __cxa_pure_virtual() {
  for (;;) {
  }
}

namespace {

// ---------------------------------------------------------------- clock

volatile uint32_t g_ms = 0;
volatile uint8_t g_adc_channel = 0;

// The millisecond tick; it also starts the next conversion, alternating the two analog
// channels, so each is sampled every 2 ms without the CPU waiting on the ADC. It and the ADC's
// interrupt let the step interrupts in (ISR_NOBLOCK: their flags clear on entry), so a step
// waits for neither.
ISR(TIMER0_COMPA_vect, ISR_NOBLOCK) {
  g_ms = g_ms + 1;
  ADMUX = _BV(REFS0) | g_adc_channel;  // AVcc reference
  ADCSRA |= _BV(ADSC);
}

uint32_t now_us() {
  const uint8_t sreg = SREG;
  cli();
  uint32_t ms = g_ms;
  uint8_t ticks = TCNT0;
  if ((TIFR0 & _BV(OCF0A)) && ticks < 249) ms++;  // a tick is pending
  SREG = sreg;
  return ms * 1000u + ticks * 4u;
}

// ---------------------------------------------------------------- UART

constexpr uint8_t kRxSize = 128;  // powers of two
constexpr uint8_t kTxSize = 128;
volatile uint8_t g_rx[kRxSize];
volatile uint8_t g_rx_head = 0;
volatile uint8_t g_rx_tail = 0;
volatile uint8_t g_tx[kTxSize];
volatile uint8_t g_tx_head = 0;
volatile uint8_t g_tx_tail = 0;

ISR(USART_RX_vect) {
  const uint8_t byte = UDR0;
  const uint8_t next = (g_rx_head + 1) & (kRxSize - 1);
  if (next != g_rx_tail) {  // full: the byte is lost (the frame fails its CRC)
    g_rx[g_rx_head] = byte;
    g_rx_head = next;
  }
}

ISR(USART_UDRE_vect) {
  if (g_tx_head == g_tx_tail) {
    UCSR0B &= static_cast<uint8_t>(~_BV(UDRIE0));
    return;
  }
  UDR0 = g_tx[g_tx_tail];
  g_tx_tail = (g_tx_tail + 1) & (kTxSize - 1);
}

void uart_init() {
  UCSR0A = _BV(U2X0);
  const uint16_t ubrr = static_cast<uint16_t>((F_CPU / 8 + BAUD / 2) / BAUD - 1);
  UBRR0H = static_cast<uint8_t>(ubrr >> 8);
  UBRR0L = static_cast<uint8_t>(ubrr);
  UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);  // 8N1
  UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

void uart_put(uint8_t byte) {
  const uint8_t next = (g_tx_head + 1) & (kTxSize - 1);
  while (next == g_tx_tail) {  // full: wait for the interrupt to drain it
  }
  g_tx[g_tx_head] = byte;
  g_tx_head = next;
  UCSR0B |= _BV(UDRIE0);
}

// ---------------------------------------------------------------- ADC

volatile uint16_t g_adc[2] = {0, 0};

ISR(ADC_vect, ISR_NOBLOCK) {
  g_adc[g_adc_channel] = ADC;
  g_adc_channel ^= 1;
}

void adc_init() {
  DIDR0 = _BV(ADC0D) | _BV(ADC1D);
  ADMUX = _BV(REFS0) | BTL6_ADC;
  ADCSRA = _BV(ADEN) | _BV(ADIE) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0);  // 125 kHz, 104 us
}

uint16_t adc_read(uint8_t channel) {
  const uint8_t sreg = SREG;
  cli();
  const uint16_t code = g_adc[channel];
  SREG = sreg;
  return code;
}

// ---------------------------------------------------------------- step generators

struct Axis {
  volatile int32_t position = 0;
  volatile int32_t target = 0;
  volatile int8_t dir = 1;
  volatile bool stop_at = false;
  volatile bool running = false;
  volatile uint16_t post = 1;  // Timer2 only: compare matches per step
  volatile uint16_t post_left = 1;
  int32_t rate = 0;
  uint8_t clock_bits = 0;  // the CS bits the timer runs with
  uint16_t top = 0;
};

Axis g_axis[2];

// One step on `bit` of port D, counted; stops the timer at a MOVE_TO's target.
#define STEP_ISR_BODY(axis, bit, stop_timer)                  \
  PORTD |= _BV(bit);                                          \
  {                                                           \
    const int32_t p = axis.position + axis.dir;               \
    axis.position = p;                                        \
    if (axis.stop_at && p == axis.target) {                   \
      stop_timer;                                             \
      axis.running = false;                                   \
    }                                                         \
  }                                                           \
  __builtin_avr_delay_cycles(8);                              \
  PORTD &= static_cast<uint8_t>(~_BV(bit));

ISR(TIMER1_COMPA_vect) { STEP_ISR_BODY(g_axis[fw::kPan], PAN_STEP_BIT, TCCR1B = _BV(WGM12)) }

ISR(TIMER2_COMPA_vect) {
  Axis& a = g_axis[fw::kTilt];
  if (a.post_left > 1) {
    a.post_left = a.post_left - 1;
    return;
  }
  a.post_left = a.post;
  STEP_ISR_BODY(a, TILT_STEP_BIT, TCCR2B = 0)
}

// Timer1: the prescaler's CS bits and the divisions it offers.
constexpr uint16_t kT1Div[] = {1, 8, 64, 256, 1024};
constexpr uint8_t kT1Cs[] = {1, 2, 3, 4, 5};
constexpr uint16_t kT2Div[] = {1, 8, 32, 64, 128, 256, 1024};
constexpr uint8_t kT2Cs[] = {1, 2, 3, 4, 5, 6, 7};

// The timer set-up for `rate` (> 0): (prescaler index, top, postscaler).
void plan(uint32_t rate, const uint16_t* div, uint8_t n, uint32_t max_ticks, uint8_t& index,
          uint16_t& top, uint16_t& post) {
  post = 1;
  for (index = 0; index < n; index++) {
    const uint32_t ticks = (F_CPU / div[index] + rate / 2) / rate;
    if (ticks <= max_ticks) {
      top = static_cast<uint16_t>(ticks > 1 ? ticks - 1 : 1);
      return;
    }
  }
  index = n - 1;
  const uint32_t base = F_CPU / div[index];
  const uint32_t total = (base + rate / 2) / rate;  // ticks per step at the slowest clock
  post = static_cast<uint16_t>((total + max_ticks - 1) / max_ticks);
  const uint32_t ticks = (total + post / 2) / post;
  top = static_cast<uint16_t>(ticks > 1 ? ticks - 1 : 1);
}

void stop_timer(uint8_t axis) {
  if (axis == fw::kPan) {
    TCCR1B = _BV(WGM12);
  } else {
    TCCR2B = 0;
  }
  g_axis[axis].running = false;
  g_axis[axis].clock_bits = 0;
}

void set_dir_pin(uint8_t axis, bool forward) {
  const uint8_t bit = axis == fw::kPan ? PAN_DIR_BIT : TILT_DIR_BIT;
  if (forward) {
    PORTD |= _BV(bit);
  } else {
    PORTD &= static_cast<uint8_t>(~_BV(bit));
  }
}

void axis_run(uint8_t axis, int32_t rate, bool stop_at, int32_t target) {
  Axis& a = g_axis[axis];
  // The timer's set-up first, with interrupts on: the divisions take hundreds of cycles, and
  // a step interrupt held off that long would come late.
  const int8_t dir = rate > 0 ? 1 : -1;
  const uint32_t magnitude = static_cast<uint32_t>(rate > 0 ? rate : -rate);
  uint8_t index = 0;
  uint16_t top = 0;
  uint16_t post = 1;
  if (rate != 0) {
    if (axis == fw::kPan) {
      plan(magnitude, kT1Div, 5, 65536, index, top, post);
    } else {
      plan(magnitude, kT2Div, 7, 256, index, top, post);
    }
  }
  const uint8_t sreg = SREG;
  cli();
  a.stop_at = stop_at;
  a.target = target;
  if (rate == 0 || (stop_at && a.position == target)) {
    stop_timer(axis);
    a.rate = 0;
    SREG = sreg;
    return;
  }
  const uint8_t cs = axis == fw::kPan ? kT1Cs[index] : kT2Cs[index];
  if (a.running && dir == a.dir && cs == a.clock_bits && top == a.top && post == a.post) {
    a.rate = rate;  // the timer makes this rate already: leave it be
    SREG = sreg;
    return;
  }
  // A new direction, or a new prescaler: restart the period from 0, so the first step comes
  // a whole period (>= 20 us at the ceiling) after the direction line has settled.
  const bool restart = !a.running || dir != a.dir || cs != a.clock_bits;
  if (dir != a.dir || !a.running) {
    set_dir_pin(axis, dir > 0);
    a.dir = dir;
  }
  if (axis == fw::kPan) {
    if (restart) {
      TCCR1B = _BV(WGM12);
      TCNT1 = 0;
      OCR1A = top;
      TIFR1 = _BV(OCF1A);
      TCCR1B = _BV(WGM12) | cs;
    } else {
      // CTC's TOP is not buffered: a TOP below the count would run the counter through
      // 0xFFFF. Near or past the new TOP, start the period again (the margin covers the
      // cycles between this read and the write of OCR1A).
      if (static_cast<uint16_t>(TCNT1 + 32) >= top) TCNT1 = 0;
      OCR1A = top;
    }
  } else {
    a.post = post;
    if (restart) {
      TCCR2B = 0;
      TCNT2 = 0;
      OCR2A = static_cast<uint8_t>(top);
      TIFR2 = _BV(OCF2A);
      a.post_left = post;
      TCCR2B = cs;
    } else {
      if (static_cast<uint16_t>(TCNT2 + 4) >= top) TCNT2 = 0;  // as Timer1's, in ticks
      OCR2A = static_cast<uint8_t>(top);
      if (a.post_left > post) a.post_left = post;
    }
  }
  a.clock_bits = cs;
  a.running = true;
  a.rate = rate;
  a.top = top;
  SREG = sreg;
}

void timers_init() {
  // Timer0: CTC, /64, 250 ticks: 1 kHz.
  TCCR0A = _BV(WGM01);
  OCR0A = 249;
  TCCR0B = _BV(CS01) | _BV(CS00);
  TIMSK0 = _BV(OCIE0A);
  // Timer1: CTC on OCR1A, stopped.
  TCCR1A = 0;
  TCCR1B = _BV(WGM12);
  TIMSK1 = _BV(OCIE1A);
  // Timer2: CTC on OCR2A, stopped.
  TCCR2A = _BV(WGM21);
  TCCR2B = 0;
  TIMSK2 = _BV(OCIE2A);
}

// ---------------------------------------------------------------- the valve's DAC

// MCP4921 (12-bit, 4.096 V reference) then a x4.88 stage offset to -10..+10 V.
void dac_write(int16_t mv) {
  int32_t code = (static_cast<int32_t>(mv) + 10000) * 4095 / 20000;
  if (code < 0) code = 0;
  if (code > 4095) code = 4095;
  const uint16_t word = static_cast<uint16_t>(0x3000 | code);  // unbuffered, gain 1, active
  PORTB &= static_cast<uint8_t>(~_BV(DAC_CS_BIT));
  for (int8_t bit = 15; bit >= 0; bit--) {
    if (word & (1u << bit)) {
      PORTB |= _BV(DAC_SDI_BIT);
    } else {
      PORTB &= static_cast<uint8_t>(~_BV(DAC_SDI_BIT));
    }
    PORTB |= _BV(DAC_SCK_BIT);
    PORTB &= static_cast<uint8_t>(~_BV(DAC_SCK_BIT));
  }
  PORTB |= _BV(DAC_CS_BIT);
}

// ---------------------------------------------------------------- the layer

uint16_t g_boots __attribute__((section(".noinit")));
uint16_t g_boots_magic __attribute__((section(".noinit")));

class AvrHal final : public fw::PulseHal {
 public:
  uint32_t micros() override { return now_us(); }
  void write(const uint8_t* data, uint8_t n) override {
    for (uint8_t i = 0; i < n; i++) uart_put(data[i]);
  }
  uint16_t boot_count() override { return g_boots; }
  void led(bool on) override {
    if (on) {
      PORTB |= _BV(LED_BIT);
    } else {
      PORTB &= static_cast<uint8_t>(~_BV(LED_BIT));
    }
  }
  void set_enable(uint8_t axis, bool on) override {
    const uint8_t bit = axis == fw::kPan ? PAN_ENABLE_BIT : TILT_ENABLE_BIT;
    if (on) {
      PORTD |= _BV(bit);
    } else {
      PORTD &= static_cast<uint8_t>(~_BV(bit));
    }
  }
  void run(uint8_t axis, int32_t rate, bool stop_at, int32_t target) override {
    axis_run(axis, rate, stop_at, target);
  }
  int32_t position(uint8_t axis) override {
    const uint8_t sreg = SREG;
    cli();
    const int32_t p = g_axis[axis].position;
    SREG = sreg;
    return p;
  }
  void set_position(uint8_t axis, int32_t counts) override {
    const uint8_t sreg = SREG;
    cli();
    g_axis[axis].position = counts;
    SREG = sreg;
  }
  bool hlfb_asserted(uint8_t axis) override {
    return !(PINB & _BV(axis == fw::kPan ? PAN_HLFB_BIT : TILT_HLFB_BIT));
  }
  bool estop_open() override { return (PINC & _BV(ESTOP_BIT)) != 0; }
  void valve_mv(int16_t mv) override { dac_write(mv); }
  uint16_t transducer_mv() override {
    return static_cast<uint16_t>(static_cast<uint32_t>(adc_read(BTL6_ADC)) * 10000u / 1023u);
  }
  uint16_t pressure_mv() override {
    return static_cast<uint16_t>(static_cast<uint32_t>(adc_read(PRESSURE_ADC)) * 5000u / 1023u);
  }
  void vacuum(bool on) override {
    if (on) {
      PORTC |= _BV(VACUUM_BIT);
    } else {
      PORTC &= static_cast<uint8_t>(~_BV(VACUUM_BIT));
    }
  }
  bool vacuum_on() override { return (PORTC & _BV(VACUUM_BIT)) != 0; }
};

AvrHal g_hal;
fw::PulseBoard g_board(g_hal, MAX_STEP_RATE);

void pins_init() {
  // Outputs low: no steps, enables off (the servos hold nothing), relay off.
  DDRD = _BV(PAN_STEP_BIT) | _BV(PAN_DIR_BIT) | _BV(PAN_ENABLE_BIT) | _BV(TILT_STEP_BIT) |
         _BV(TILT_DIR_BIT) | _BV(TILT_ENABLE_BIT);
  PORTD = _BV(PD0);  // RX pull-up
  DDRB = _BV(DAC_CS_BIT) | _BV(DAC_SDI_BIT) | _BV(DAC_SCK_BIT) | _BV(LED_BIT);
  PORTB = _BV(PAN_HLFB_BIT) | _BV(TILT_HLFB_BIT) | _BV(DAC_CS_BIT);  // pull-ups, CS idle high
  DDRC = _BV(VACUUM_BIT);
  PORTC = _BV(ESTOP_BIT);  // pull-up
}

}  // namespace

int main() {
  const uint8_t cause = MCUSR;
  MCUSR = 0;
  wdt_disable();
  if ((cause & _BV(PORF)) || g_boots_magic != 0xB007) {
    g_boots = 0;
    g_boots_magic = 0xB007;
  }
  if (g_boots != 0xFFFF) g_boots++;
  pins_init();
  timers_init();
  uart_init();
  adc_init();
  sei();
  // The hardware watchdog resets a firmware that stops running its loop (the protocol's
  // watchdog needs the loop); the reset makes every output safe.
  wdt_enable(WDTO_250MS);
  g_board.boot();
  set_sleep_mode(SLEEP_MODE_IDLE);
  uint32_t polled_ms = 0;
  for (;;) {
    wdt_reset();
    while (g_rx_tail != g_rx_head) {
      const uint8_t byte = g_rx[g_rx_tail];
      g_rx_tail = (g_rx_tail + 1) & (kRxSize - 1);
      g_board.receive(byte);
    }
    cli();
    const uint32_t ms = g_ms;
    sei();
    if (ms != polled_ms) {  // once per millisecond tick: watchdog, streams, ramps, inputs
      polled_ms = ms;
      g_board.poll();
    }
    // Idle until the next interrupt (a byte, the tick, a step), unless one came meanwhile:
    // sei's next instruction is the sleep, so no wake-up is lost between the test and it.
    cli();
    if (g_rx_tail == g_rx_head && g_ms == polled_ms) {
      sleep_enable();
      sei();
      sleep_cpu();
      sleep_disable();
    }
    sei();
  }
}
