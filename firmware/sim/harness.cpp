// Firmware in the loop: the Uno's .elf on simavr (ATmega328P, 16 MHz), its UART0 on a
// pseudo-terminal, and the counter board's core (built for the host) behind a second one,
// counting the step pulses the simulated AVR really produced.
//
//   avr_harness FIRMWARE.elf [--fast] [--boot-ms N]
//
// Control channel (text lines; the process's stdout is redirected to stderr so that nothing
// simavr prints can corrupt it):
//   out:  ready <pulse-pty> <counter-pty>
//         s <t_us> <pan_steps> <tilt_steps> <pan_en> <tilt_en> <valve_mv> <vacuum>  every 1 ms
//         m <axis> <edges> <first_cycle> <last_cycle> <min_period> <max_period> <min_high> <max_high>
//         c <cycles> <masked_cycles> <uart_in> <uart_out>
//                                             (cycles run, of them with interrupts off, and the
//                                             bytes into and out of the AVR's UART)
//         t <cycles>                          (the last request's round trip, see below)
//   in:   a <btl6_mv> <pressure_mv>           the analog inputs, mV at the connectors
//         f <axis> <0|1>                      that ClearPath's fault (HLFB deasserted)
//         e <0|1>                             the e-stop loop open
//         m | c | t                           report (and restart) the statistics
//         r                                   press reset
//         q                                   quit
//
// The AVR runs paced to the wall clock (--fast: as fast as it can, for the bench). Opening the
// pulse board's port resets it, as DTR does on a Uno: it is held in reset for --boot-ms (the
// bootloader), then boots and says READY. The round trip is from the first byte of a request
// entering the UART (after the line was idle) to the delimiter of the reply leaving it.
#include <errno.h>
#include <fcntl.h>
#include <pty.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_adc.h>
#include <simavr/avr_extint.h>
#include <simavr/avr_ioport.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>

#include "../core/counter_board.h"
#include "../host/hal_host.h"

namespace {

constexpr uint64_t kHz = 16000000;
constexpr uint64_t kServiceCycles = 1600;  // 100 us
constexpr uint64_t kReportCycles = 16000;  // 1 ms

avr_t* g_avr = nullptr;
int g_ctl = 1;

// The AVR sleeping: simavr skips its cycles to the next timer event and would then wait on the
// wall clock; the pacing here does that instead.
void no_wait(avr_t*, avr_cycle_count_t) {}

// INT0/INT1 sit on D2/D3 (pan's step and direction; the firmware never enables them). simavr
// polls a low level on them every cycle unless told not to, which made the AVR ~8x slower.
// Its reset turns the polling back on, so this follows every reset.
void reset_avr() {
  avr_reset(g_avr);
  avr_extint_set_strict_lvl_trig(g_avr, 0, 0);
  avr_extint_set_strict_lvl_trig(g_avr, 1, 0);
}

// Wakes the loop every 100 us of AVR time so the ports are serviced while the AVR sleeps.
avr_cycle_count_t service_timer(avr_t*, avr_cycle_count_t when, void*) {
  return when + 1600;
}

double wall_s() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

void ctl_printf(const char* fmt, ...) __attribute__((format(printf, 1, 2)));
void ctl_printf(const char* fmt, ...) {
  char line[256];
  va_list args;
  va_start(args, fmt);
  const int n = vsnprintf(line, sizeof line, fmt, args);
  va_end(args);
  if (n > 0 && write(g_ctl, line, static_cast<size_t>(n)) < 0) exit(0);  // the reader is gone
}

// ---------------------------------------------------------------- a pseudo-terminal end

struct Pty {
  int master = -1;
  char name[64] = {};
  bool host_open = false;
  bool just_opened = false;

  void open_pty() {
    int slave = -1;
    if (openpty(&master, &slave, name, nullptr, nullptr) < 0) {
      perror("openpty");
      exit(1);
    }
    termios tio;
    tcgetattr(slave, &tio);
    cfmakeraw(&tio);
    tcsetattr(slave, TCSANOW, &tio);
    close(slave);  // the host opens it by name; until then the master reads EIO
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
  }
  // Bytes from the host (n >= 0), or -1 while nobody has the port open.
  ssize_t read_some(uint8_t* buffer, size_t size) {
    const ssize_t n = read(master, buffer, size);
    if (n > 0 || (n < 0 && errno == EAGAIN)) {
      if (!host_open) just_opened = true;
      host_open = true;
      return n > 0 ? n : 0;
    }
    host_open = false;
    return -1;
  }
  void send(const uint8_t* data, size_t n) {
    if (!host_open) return;
    const ssize_t written = write(master, data, n);
    (void)written;  // a full line loses bytes, as a UART would
  }
};

// ---------------------------------------------------------------- the pulse board's pins

struct StepStats {
  uint64_t edges = 0;
  uint64_t first = 0;
  uint64_t last = 0;
  uint64_t min_period = UINT64_MAX;
  uint64_t max_period = 0;
  uint64_t rise = 0;
  uint64_t min_high = UINT64_MAX;
  uint64_t max_high = 0;
};

struct Axis {
  bool dir = false;
  bool enable = false;
  bool step = false;
  bool fault = false;
  int64_t steps = 0;  // the pulses it made, signed by the direction line
  StepStats stats;
};

Axis g_axis[2];
fw::HostCounterHal g_counter_hal;
fw::CounterBoard g_counter(g_counter_hal);

// The valve's DAC (MCP4921 on bit-banged SPI: CS PB2, SDI PB3, SCK PB4).
bool g_cs = true;
bool g_sdi = false;
uint16_t g_shift = 0;
uint8_t g_bits = 0;
int g_valve_mv = 0;
bool g_vacuum = false;

// An input driven from outside. simavr raises a pulled-up input pin to 1 on every write to its
// PORT register unless the pin has an external value, so the level is set as that too.
uint8_t g_external[3] = {0, 0, 0};  // B, C, D: the value of each driven pin (all are driven)
const uint8_t kDrivenMask[3] = {0x03, 0x08, 0x00};

void drive_input(char port, uint8_t pin, bool level) {
  const int index = port - 'B';
  if (level) {
    g_external[index] = static_cast<uint8_t>(g_external[index] | (1u << pin));
  } else {
    g_external[index] = static_cast<uint8_t>(g_external[index] & ~(1u << pin));
  }
  avr_ioport_external_t external;
  external.name = static_cast<unsigned char>(port) & 0x7F;
  external.mask = kDrivenMask[index];
  external.value = g_external[index];
  avr_ioctl(g_avr, AVR_IOCTL_IOPORT_SET_EXTERNAL(port), &external);
  avr_raise_irq(avr_io_getirq(g_avr, AVR_IOCTL_IOPORT_GETIRQ(port), pin), level ? 1 : 0);
}

void hlfb_update(uint8_t axis) {
  // The ClearPath asserts HLFB (pulls the line low) while enabled and not faulted.
  const bool asserted = g_axis[axis].enable && !g_axis[axis].fault;
  drive_input('B', axis, !asserted);
}

void on_step(uint8_t axis, bool level) {
  Axis& a = g_axis[axis];
  const uint64_t now = g_avr->cycle;
  StepStats& s = a.stats;
  if (level && !a.step) {
    a.steps += a.dir ? 1 : -1;
    g_counter_hal.count[axis].step(a.dir);  // the Teensy's step interrupt
    if (s.edges == 0) {
      s.first = now;
    } else {
      const uint64_t period = now - s.last;
      if (period < s.min_period) s.min_period = period;
      if (period > s.max_period) s.max_period = period;
    }
    s.last = now;
    s.rise = now;
    s.edges++;
  } else if (!level && a.step && s.edges > 0) {
    const uint64_t high = now - s.rise;
    if (high < s.min_high) s.min_high = high;
    if (high > s.max_high) s.max_high = high;
  }
  a.step = level;
}

void on_port_d(avr_irq_t* irq, uint32_t value, void*) {
  const bool level = value != 0;
  switch (irq->irq) {
    case 2: on_step(0, level); break;
    case 3: g_axis[0].dir = level; break;
    case 4: g_axis[0].enable = level; hlfb_update(0); break;
    case 5: on_step(1, level); break;
    case 6: g_axis[1].dir = level; break;
    case 7: g_axis[1].enable = level; hlfb_update(1); break;
    default: break;
  }
}

void on_port_b(avr_irq_t* irq, uint32_t value, void*) {
  const bool level = value != 0;
  switch (irq->irq) {
    case 2:  // CS: low starts a word, high latches it
      if (level && !g_cs && g_bits == 16) {
        const int code = g_shift & 0x0FFF;
        g_valve_mv = code * 20000 / 4095 - 10000;
      }
      if (!level) g_bits = 0;
      g_cs = level;
      break;
    case 3: g_sdi = level; break;
    case 4:
      if (level && !g_cs) {
        g_shift = static_cast<uint16_t>((g_shift << 1) | (g_sdi ? 1 : 0));
        g_bits++;
      }
      break;
    default: break;
  }
}

void on_port_c(avr_irq_t* irq, uint32_t value, void*) {
  if (irq->irq == 2) g_vacuum = value != 0;
}

// ---------------------------------------------------------------- the UART

Pty g_pulse_pty;
Pty g_counter_pty;
uint8_t g_to_avr[4096];
size_t g_to_avr_head = 0;
size_t g_to_avr_tail = 0;
bool g_xoff = false;
bool g_booting = false;
uint64_t g_boot_until = 0;
uint64_t g_rt_start = 0;
uint64_t g_rt_last = 0;
bool g_rt_open = false;

uint64_t g_uart_in = 0;
uint64_t g_uart_out = 0;

void on_uart_out(avr_irq_t*, uint32_t value, void*) {
  const uint8_t byte = static_cast<uint8_t>(value);
  if (g_booting) return;
  g_uart_out++;
  g_pulse_pty.send(&byte, 1);
  if (byte == 0 && g_rt_open) {
    g_rt_last = g_avr->cycle - g_rt_start;
    g_rt_open = false;
  }
}
void on_xon(avr_irq_t*, uint32_t, void*) { g_xoff = false; }
void on_xoff(avr_irq_t*, uint32_t, void*) { g_xoff = true; }

void feed_avr() {
  avr_irq_t* input = avr_io_getirq(g_avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  while (!g_xoff && g_to_avr_tail != g_to_avr_head) {
    if (!g_rt_open) {
      g_rt_start = g_avr->cycle;
      g_rt_open = true;
    }
    avr_raise_irq(input, g_to_avr[g_to_avr_tail]);
    g_uart_in++;
    g_to_avr_tail = (g_to_avr_tail + 1) % sizeof g_to_avr;
  }
}

void service_ptys() {
  uint8_t buffer[512];
  const ssize_t n = g_pulse_pty.read_some(buffer, sizeof buffer);
  if (g_pulse_pty.just_opened) {
    g_pulse_pty.just_opened = false;
    // DTR resets the Uno; the bootloader eats what arrives meanwhile.
    reset_avr();
    g_booting = true;
    g_to_avr_head = g_to_avr_tail = 0;
  }
  if (n > 0 && !g_booting) {
    for (ssize_t i = 0; i < n; i++) {
      g_to_avr[g_to_avr_head] = buffer[i];
      g_to_avr_head = (g_to_avr_head + 1) % sizeof g_to_avr;
    }
  }
  feed_avr();
  const ssize_t m = g_counter_pty.read_some(buffer, sizeof buffer);
  g_counter_hal.now_us = static_cast<uint32_t>(g_avr->cycle / 16);
  for (ssize_t i = 0; i < m; i++) g_counter.receive(buffer[i]);
  g_counter.poll();
  if (g_counter_hal.out.length) {
    g_counter_pty.send(g_counter_hal.out.data, g_counter_hal.out.length);
    g_counter_hal.out.clear();
  }
}

// ---------------------------------------------------------------- the control channel

char g_line[256];
size_t g_line_length = 0;
uint64_t g_masked = 0;
uint64_t g_counted_from = 0;

void set_adc(int channel, int connector_mv, int divider) {
  int pin_mv = connector_mv / divider;
  if (pin_mv < 0) pin_mv = 0;
  if (pin_mv > 5000) pin_mv = 5000;
  avr_raise_irq(avr_io_getirq(g_avr, AVR_IOCTL_ADC_GETIRQ, channel), static_cast<uint32_t>(pin_mv));
}

bool command(const char* line) {
  int a = 0;
  int b = 0;
  switch (line[0]) {
    case 'a':
      if (sscanf(line + 1, "%d %d", &a, &b) == 2) {
        set_adc(0, a, 2);  // BTL6: 0-10 V through a 1:2 divider
        set_adc(1, b, 1);
      }
      break;
    case 'f':
      if (sscanf(line + 1, "%d %d", &a, &b) == 2 && (a == 0 || a == 1)) {
        g_axis[a].fault = b != 0;
        hlfb_update(static_cast<uint8_t>(a));
      }
      break;
    case 'e':
      if (sscanf(line + 1, "%d", &a) == 1) {
        drive_input('C', 3, a != 0);
      }
      break;
    case 'm':
      for (int axis = 0; axis < 2; axis++) {
        StepStats& s = g_axis[axis].stats;
        ctl_printf("m %d %llu %llu %llu %llu %llu %llu %llu\n", axis,
                   static_cast<unsigned long long>(s.edges), static_cast<unsigned long long>(s.first),
                   static_cast<unsigned long long>(s.last),
                   static_cast<unsigned long long>(s.edges > 1 ? s.min_period : 0),
                   static_cast<unsigned long long>(s.max_period),
                   static_cast<unsigned long long>(s.edges ? s.min_high : 0),
                   static_cast<unsigned long long>(s.max_high));
        s = StepStats{};
      }
      break;
    case 'c':
      ctl_printf("c %llu %llu %llu %llu\n",
                 static_cast<unsigned long long>(g_avr->cycle - g_counted_from),
                 static_cast<unsigned long long>(g_masked),
                 static_cast<unsigned long long>(g_uart_in),
                 static_cast<unsigned long long>(g_uart_out));
      g_counted_from = g_avr->cycle;
      g_masked = 0;
      g_uart_in = g_uart_out = 0;
      break;
    case 't':
      ctl_printf("t %llu\n", static_cast<unsigned long long>(g_rt_last));
      break;
    case 'r':
      reset_avr();
      break;
    case 'q':
      return false;
    default:
      break;
  }
  return true;
}

bool service_control() {
  char buffer[512];
  const ssize_t n = read(0, buffer, sizeof buffer);
  if (n == 0) return false;  // the parent is gone
  for (ssize_t i = 0; i < n; i++) {
    if (buffer[i] == '\n') {
      g_line[g_line_length] = 0;
      g_line_length = 0;
      if (!command(g_line)) return false;
    } else if (g_line_length + 1 < sizeof g_line) {
      g_line[g_line_length++] = buffer[i];
    }
  }
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  const char* elf = nullptr;
  bool fast = false;
  int boot_ms = 300;
  for (int i = 1; i < argc; i++) {
    if (strcmp(argv[i], "--fast") == 0) {
      fast = true;
    } else if (strcmp(argv[i], "--boot-ms") == 0 && i + 1 < argc) {
      boot_ms = atoi(argv[++i]);
    } else {
      elf = argv[i];
    }
  }
  if (elf == nullptr) {
    fprintf(stderr, "usage: %s FIRMWARE.elf [--fast] [--boot-ms N]\n", argv[0]);
    return 2;
  }
  signal(SIGPIPE, SIG_IGN);
  g_ctl = dup(1);
  dup2(2, 1);
  fcntl(0, F_SETFL, fcntl(0, F_GETFL) | O_NONBLOCK);

  elf_firmware_t firmware;
  memset(&firmware, 0, sizeof firmware);
  if (elf_read_firmware(elf, &firmware) != 0) {
    fprintf(stderr, "cannot read %s\n", elf);
    return 1;
  }
  g_avr = avr_make_mcu_by_name("atmega328p");
  if (g_avr == nullptr) return 1;
  avr_init(g_avr);
  g_avr->log = LOG_ERROR;
  firmware.frequency = kHz;
  avr_load_firmware(g_avr, &firmware);
  g_avr->frequency = kHz;
  g_avr->vcc = g_avr->avcc = g_avr->aref = 5000;
  g_avr->sleep = no_wait;
  avr_extint_set_strict_lvl_trig(g_avr, 0, 0);
  avr_extint_set_strict_lvl_trig(g_avr, 1, 0);
  avr_cycle_timer_register(g_avr, kServiceCycles, service_timer, nullptr);

  uint32_t flags = 0;
  avr_ioctl(g_avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~AVR_UART_FLAG_STDIO;
  avr_ioctl(g_avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  avr_irq_register_notify(avr_io_getirq(g_avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                          on_uart_out, nullptr);
  avr_irq_register_notify(avr_io_getirq(g_avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                          on_xon, nullptr);
  avr_irq_register_notify(avr_io_getirq(g_avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                          on_xoff, nullptr);
  for (int pin = 2; pin <= 7; pin++) {
    avr_irq_register_notify(avr_io_getirq(g_avr, AVR_IOCTL_IOPORT_GETIRQ('D'), pin), on_port_d,
                            nullptr);
  }
  for (int pin = 2; pin <= 4; pin++) {
    avr_irq_register_notify(avr_io_getirq(g_avr, AVR_IOCTL_IOPORT_GETIRQ('B'), pin), on_port_b,
                            nullptr);
  }
  avr_irq_register_notify(avr_io_getirq(g_avr, AVR_IOCTL_IOPORT_GETIRQ('C'), 2), on_port_c,
                          nullptr);
  hlfb_update(0);
  hlfb_update(1);
  drive_input('C', 3, false);  // the e-stop loop closed
  set_adc(0, 5000, 2);
  set_adc(1, 500, 1);

  g_pulse_pty.open_pty();
  g_counter_pty.open_pty();
  g_counter.boot();
  g_counter_hal.out.clear();  // nobody listens yet
  ctl_printf("ready %s %s\n", g_pulse_pty.name, g_counter_pty.name);

  const double start = wall_s();
  uint64_t next_service = 0;
  uint64_t next_report = kReportCycles;
  for (;;) {
    const uint64_t before = g_avr->cycle;
    const int state = avr_run(g_avr);
    if (!g_avr->sreg[S_I]) g_masked += g_avr->cycle - before;
    if (state == cpu_Done || state == cpu_Crashed) {
      fprintf(stderr, "avr stopped (state %d)\n", state);
      return 1;
    }
    if (g_avr->cycle < next_service) continue;
    next_service = g_avr->cycle + kServiceCycles;
    if (g_booting && g_boot_until == 0) {
      g_boot_until = g_avr->cycle + static_cast<uint64_t>(boot_ms) * (kHz / 1000);
    } else if (g_booting && g_avr->cycle >= g_boot_until) {
      g_booting = false;
      g_boot_until = 0;
      reset_avr();  // the bootloader hands over: the firmware starts and says READY
      hlfb_update(0);
      hlfb_update(1);
    }
    service_ptys();
    if (!service_control()) return 0;
    if (g_avr->cycle >= next_report) {
      next_report += kReportCycles;
      ctl_printf("s %llu %lld %lld %d %d %d %d\n",
                 static_cast<unsigned long long>(g_avr->cycle / 16),
                 static_cast<long long>(g_axis[0].steps), static_cast<long long>(g_axis[1].steps),
                 g_axis[0].enable, g_axis[1].enable, g_valve_mv, g_vacuum);
    }
    if (!fast) {
      const double ahead = static_cast<double>(g_avr->cycle) / kHz - (wall_s() - start);
      if (ahead > 0.0005) {
        timespec ts = {0, static_cast<long>(ahead * 1e9)};
        nanosleep(&ts, nullptr);
      }
    }
  }
}
