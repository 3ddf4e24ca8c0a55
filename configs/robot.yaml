# harvestd on the real robot: the two boards over USB serial, the RealSense D435i.
#
# Only what differs from the built-in defaults (the paper's robot: links, joint limits, gains,
# counts per revolution; see `harvestd check-config` and docs/) is set here, plus every field of
# the serial drivers so that each can be reviewed on the bench. The wire protocol these settings
# drive is docs/protocol.md.
#
# Before the first run: replace the two by-id paths with your boards' (`ls /dev/serial/by-id/`),
# and check that arm.pan/tilt counts_per_rev keep the peak step rate under what the Uno makes
# (about 50,000 steps/s for one axis; `harvestd check-config` refuses a config that exceeds
# arm.max_step_rate_hz).

# The camera's extrinsics and the marker's offset as `harvestd calibrate` measured them, laid
# over what this file says (docs/operations.md, "Calibrating the camera"). Absent until the
# first calibration: then the values below (or the defaults) hold.
include_optional: [calibration.yaml]

drivers:
  kind: serial                      # the boards, over docs/protocol.md

  pulse_board:                      # Arduino Uno: step pulses, enables, S2 valve, BTL6, vacuum
    # A by-id link survives replugging and names the board, unlike /dev/ttyACM0.
    path: /dev/serial/by-id/usb-Arduino__www.arduino.cc__0043_75735323935351F0E1A1-if00
    baud: 115200                    # bits/s; 1000000 for 500 Hz, or host_pi at 200 Hz (protocol.md 10)
    wait_ready: true                # the Uno resets when the port opens: wait for its READY
    ready_timeout_s: 2.5            # its bootloader takes ~1.5-2 s; then HELLO anyway
    stream_hz: 100.0                # BTL6 + pressure samples pushed per second (0 = polled)

  counter_board:                    # Teensy: counts the step pulses (native USB)
    path: /dev/serial/by-id/usb-Teensyduino_USB_Serial_4913380-if00
    baud: 115200                    # nominal: native USB ignores it
    wait_ready: false               # a Teensy does not reset on open
    ready_timeout_s: 2.5            # unused while wait_ready is false
    stream_hz: 200.0                # COUNTS pushed per second; match control.rate_hz

  link:                             # both ports
    reply_timeout_ms: 25.0          # per attempt; a round trip at 115200 is ~2 ms + USB
    retries: 2                      # resends of an unanswered request before LinkLost
    handshake_timeout_s: 1.0        # HELLO and CONFIGURE, all attempts together
    watchdog_ms: 100                # a board goes safe after this long without a frame
    heartbeat_ms: 25                # PING when nothing else was sent for this long (<= half)
    backoff_initial_s: 0.1          # first wait before reconnecting a lost port
    backoff_max_s: 2.0              # longest wait between reconnect attempts
    backoff_factor: 2.0             # wait multiplier after each failed attempt
    ring_frames: 64                 # last frames logged when a link faults

  transducer:                       # BTL6 analog out at the Uno, and the S2 set-point scale
    zero_mv: 500.0                  # reading at carriage 0 m (calibrate: read at the stop)
    mv_per_m: 14754.0               # slope: 9 V over the 0.61 m stroke
    valid_min_mv: 200.0             # below: the BTL6 is faulted (no magnet), not a position
    valid_max_mv: 9800.0            # above: faulted

  pressure_sensor:                  # vacuum sensor at the tube, at the Uno
    zero_mv: 500.0                  # reading at ambient (no vacuum)
    mv_per_kpa: 40.0                # slope: 4 V over 100 kPa of vacuum
    valid_min_mv: 200.0             # below: sensor fault (open wire)
    valid_max_mv: 4800.0            # above: sensor fault (short)

  emulator:                         # only for drivers.kind: emulated; unused here
    boot_s: 0.3                     # emulated Uno's reset-on-open
    tick_s: 0.001                   # emulated boards' main-loop period
    max_step_rate_hz: 50000         # emulated Uno's pulse-rate ceiling

camera:
  kind: realsense                   # the D435i through pyrealsense2 (the realsense extra)
  fps: 30.0                         # depth and colour frame rate
  capture_timeout_s: 1.0            # no new frame for this long is a camera fault
  intrinsics:                       # stream size; fx..cy are read from the device
    width_px: 1280
    height_px: 720

perception:
  detector: learned                 # the trained network (colour: red round blobs, the old one)
  learned:                          # harvestd/perception/models/MODEL_CARD.md: data, figures
    model_path: null                # null: the model shipped in the package
    input_scale: 0.75               # network px per image px: 1280x720 runs as 960x544
    score_threshold: 0.255          # heatmap peaks scoring less are no apple (0..1)
    nms_iou: 0.5                    # of two boxes overlapping more, the weaker is dropped
    nms_contained: 0.9              # of two, one this much inside the other: the weaker too
    threads: 2                      # ONNX Runtime threads in the perception worker

pick:
  vacuum:
    safe_state: "off"               # vacuum on any fault, stop, or board watchdog ("off"/"on")
