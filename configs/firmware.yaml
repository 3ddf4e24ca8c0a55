# harvestd on the real firmware: the real serial code (docs/protocol.md, pyserial-asyncio-fast)
# talks over pseudo-ttys to the Uno's own image running on simavr (firmware/, docs/firmware.md)
# and to the counter board's core built for the host, which counts the pulses the simulated
# AVR produced; the plant moves on those pulses, the camera is the simulated one on it.
#
#   make firmware && harvestd sim --config configs/firmware.yaml --json
#
# Everything not set here keeps the built-in default (the paper's robot, docs/simulation.md).

drivers:
  kind: firmware                    # serial code + the real firmware over pseudo-ttys

  pulse_board:                      # the simulated Uno (the path is replaced by its pty)
    path: firmware-pulse-board      # unused: each run makes its own pty and symlink
    baud: 115200                    # the image's UART runs at this (make firmware BAUD=...)
    wait_ready: true                # the simulated Uno resets on open, as a real one does
    ready_timeout_s: 2.5            # longest wait for its READY
    stream_hz: 100.0                # BTL6 + pressure samples pushed per second

  counter_board:                    # the counter core (the Teensy's firmware, host-built)
    path: firmware-counter-board    # unused: replaced by its pty
    baud: 1000000                   # nominal on a pty
    wait_ready: false               # no reset on open
    ready_timeout_s: 2.5            # unused while wait_ready is false
    stream_hz: 200.0                # COUNTS pushed per second; matches control.rate_hz

  link:
    reply_timeout_ms: 50.0          # per attempt; generous: the AVR shares the machine
    retries: 2                      # resends before LinkLost
    handshake_timeout_s: 1.0        # HELLO and CONFIGURE, all attempts together
    watchdog_ms: 300                # the boards go safe after this long without frames: the real
                                    # firmware keeps its own time, so a host stall (inline
                                    # perception on a shared CPU: up to ~100 ms here) counts
    heartbeat_ms: 25                # PING when idle (at most half of watchdog_ms)
    backoff_initial_s: 0.1          # first reconnect wait
    backoff_max_s: 1.0              # reconnect wait ceiling
    backoff_factor: 2.0             # reconnect wait growth
    ring_frames: 64                 # frames logged on a link fault

  transducer:                       # the scaling both ends use (the plant's BTL6 obeys it)
    zero_mv: 500.0                  # reading at 0 m
    mv_per_m: 14754.0               # slope
    valid_min_mv: 200.0             # below: sensor fault
    valid_max_mv: 9800.0            # above: sensor fault

  pressure_sensor:                  # the plant's vacuum sensor's scaling
    zero_mv: 500.0                  # reading at no vacuum
    mv_per_kpa: 40.0                # slope
    valid_min_mv: 200.0             # below: sensor fault
    valid_max_mv: 4800.0            # above: sensor fault

  firmware:                         # the real firmware in the loop (make firmware builds both)
    elf: firmware/build/pulse_board.elf   # the Uno's image, run on simavr at 16 MHz
    harness: firmware/build/avr_harness   # simavr + the counter board's core, each on a pty
    boot_s: 0.3                     # reset-on-open until the firmware starts (a real Uno ~2 s)
    tick_s: 0.001                   # how often the plant takes the AVR's pulses and pins

camera:
  kind: sim                         # the simulated D435i, rendering the same plant

sim:
  realtime: true                    # required: the simulated AVR is paced to the wall clock
