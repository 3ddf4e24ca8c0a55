# harvestd on emulated boards: the real serial code (docs/protocol.md, pyserial-asyncio-fast)
# talks over pseudo-ttys to emulations of the Uno and the Teensy firmware, which move the
# simulated plant; the camera is the simulated one on the same plant.
#
#   harvestd sim --config configs/emulated.yaml --json
#
# Everything not set here keeps the built-in default (the paper's robot, docs/simulation.md).

drivers:
  kind: emulated                    # serial code + emulated boards over pseudo-ttys

  pulse_board:                      # the emulated Uno (the path is replaced by its pty)
    path: emulated-pulse-board      # unused: each run makes its own pty and symlink
    baud: 1000000                   # nominal on a pty
    wait_ready: true                # the emulated Uno resets on open, as a real one does
    ready_timeout_s: 2.5            # longest wait for its READY
    stream_hz: 100.0                # BTL6 + pressure samples pushed per second

  counter_board:                    # the emulated Teensy
    path: emulated-counter-board    # unused: replaced by its pty
    baud: 1000000                   # nominal on a pty
    wait_ready: false               # no reset on open
    ready_timeout_s: 2.5            # unused while wait_ready is false
    stream_hz: 200.0                # COUNTS pushed per second; matches control.rate_hz

  link:
    reply_timeout_ms: 50.0          # per attempt; generous: both ends share one Python process
    retries: 2                      # resends before LinkLost
    handshake_timeout_s: 1.0        # HELLO and CONFIGURE, all attempts together
    watchdog_ms: 300                # the emulated boards go safe after this long without frames:
                                    # they share the host's event loop, so a stall of the host
                                    # (a render thread holding the GIL on a loaded machine: over
                                    # 100 ms here) delays the host's frames past it
    heartbeat_ms: 25                # PING when idle (at most half of watchdog_ms)
    backoff_initial_s: 0.1          # first reconnect wait
    backoff_max_s: 1.0              # reconnect wait ceiling
    backoff_factor: 2.0             # reconnect wait growth
    ring_frames: 64                 # frames logged on a link fault

  transducer:                       # the scaling both ends use (the emulated BTL6 obeys it)
    zero_mv: 500.0                  # reading at 0 m
    mv_per_m: 14754.0               # slope
    valid_min_mv: 200.0             # below: sensor fault
    valid_max_mv: 9800.0            # above: sensor fault

  pressure_sensor:                  # the emulated vacuum sensor's scaling
    zero_mv: 500.0                  # reading at no vacuum
    mv_per_kpa: 40.0                # slope
    valid_min_mv: 200.0             # below: sensor fault
    valid_max_mv: 4800.0            # above: sensor fault

  emulator:
    boot_s: 0.3                     # the emulated Uno's reset-on-open until READY (a real one ~2 s)
    tick_s: 0.001                   # how often the boards advance the plant, watchdog, streams
    max_step_rate_hz: 50000         # the pulse-rate ceiling the emulated Uno reports

camera:
  kind: sim                         # the simulated D435i, rendering the same plant

sim:
  realtime: true                    # required: pty bytes move on the wall clock, not virtual time
