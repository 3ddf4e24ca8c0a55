# harvestd configuration: the built-in defaults (the paper's robot on simulated drivers).
# Every field with its meaning, unit and bounds (harvestd show-config).
# Links d1, d2, d3 of eq. 1, the three joints and the home pose.
arm:
  # height of the pan-tilt centre (> 0.0, <= 2.0)
  d1_m: 0.0635
  # lateral offset of the centre (>= -2.0, <= 2.0)
  d2_m: 0.0889
  # pan-tilt centre to tube mouth (> 0.0, <= 3.0)
  d3_m: 0.6985
  # Pan (phi): a 45:1 parallel-shaft gearbox. 400 deg/s is 40,000 steps/s at 800 counts per motor
  # turn (3000 rpm, under the servo's 4000); 1600 deg/s^2 is the gearbox's 10.02 N·m on 0.18
  # kg·m^2, halved.
  pan:
    # lower position limit (>= -90.0, <= 90.0)
    min_deg: -25.0
    # upper position limit (>= -90.0, <= 90.0)
    max_deg: 25.0
    # joint speed limit: the pulse board's step rate or the servo's 4000 rpm through the gearbox, whichever binds (docs/simulation.md, Joint limits) (> 0.0, <= 600.0)
    max_velocity_deg_s: 400.0
    # joint acceleration limit: the gearbox's rated torque on the arm's inertia with an apple held, halved (docs/simulation.md, Joint limits) (> 0.0, <= 20000.0)
    max_acceleration_deg_s2: 1600.0
    # motor turns per joint turn (> 0.0, <= 1000.0)
    gear_ratio: 45.0
    # step pulses per motor turn (>= 100, <= 51200)
    counts_per_rev: 800
    # gearbox backlash, joint side: the counted angle is corrected for it by the last drive direction (docs/control.md) (>= 0.0, <= 5.0)
    backlash_deg: 0.1
  # Tilt (theta): an 80:1 worm gearbox. 225 deg/s is 40,000 steps/s at 800 counts per motor turn;
  # 1000 deg/s^2 is the gearbox's 10.17 N·m, less the arm's weight, on 0.20 kg·m^2, halved.
  tilt:
    # lower position limit (>= -90.0, <= 90.0)
    min_deg: -25.0
    # upper position limit (>= -90.0, <= 90.0)
    max_deg: 25.0
    # joint speed limit: the pulse board's step rate or the servo's 4000 rpm through the gearbox, whichever binds (docs/simulation.md, Joint limits) (> 0.0, <= 600.0)
    max_velocity_deg_s: 225.0
    # joint acceleration limit: the gearbox's rated torque, less the arm's weight, on the arm's inertia with an apple held, halved (docs/simulation.md, Joint limits) (> 0.0, <= 20000.0)
    max_acceleration_deg_s2: 1000.0
    # motor turns per joint turn (> 0.0, <= 1000.0)
    gear_ratio: 80.0
    # step pulses per motor turn (>= 100, <= 51200)
    counts_per_rev: 800
    # worm gearbox backlash, joint side: the counted angle is corrected for it by the last drive direction (docs/control.md) (>= 0.0, <= 5.0)
    backlash_deg: 0.2
  # The pneumatic rodless cylinder carrying the pan-tilt module (stroke 0.61 m).
  prismatic:
    # carriage retracted end (>= 0.0, <= 2.0)
    min_m: 0.0
    # carriage extended end (stroke) (>= 0.0, <= 2.0)
    max_m: 0.61
    # the S2's own set-point loop, or a host PI on the BTL6
    mode: s2_setpoint
    # a BTL6 reads the carriage position
    transducer_fitted: true
    # Host PI on the BTL6 reading, driving the S2 valve command voltage.
    pi:
      # volts per metre of error (> 0.0, <= 1000.0)
      kp_v_per_m: 30.0
      # volts per metre-second (>= 0.0, <= 1000.0)
      ki_v_per_m_s: 6.0
      # valve command floor (>= -10.0, <= 10.0)
      output_min_v: 0.0
      # valve command ceiling (>= -10.0, <= 10.0)
      output_max_v: 10.0
      # valve command that holds still (>= -10.0, <= 10.0)
      null_v: 5.0
    # how far past its set-point the S2 stops, in the direction of travel, before a leg has measured it (the paper's S2 stopped at 0.111 / 0.208 / 0.311 m for 0.1 / 0.2 / 0.3 m set-points); learnt from each leg after, and forgotten on reset (>= -0.05, <= 0.05)
    s2_overrun_prior_m: 0.01
    # a learnt overrun beyond this is a disturbance, not the valve's steady error (> 0.0, <= 0.2)
    s2_overrun_max_m: 0.05
    # the learnt overrun of a band of travel is the mean of its latest this many legs (1: the latest leg alone, which carries its spread into the next) (>= 1, <= 1000)
    s2_overrun_legs: 8
    # the S2 makes no move for a set-point change within its dead band: the shortest leg sent (> 0.0, <= 0.1)
    s2_min_leg_m: 0.005
  # Where the arm waits between picks and releases the apple.
  home:
    # home pan (>= -90.0, <= 90.0)
    pan_deg: 0.0
    # home tilt (>= -90.0, <= 90.0)
    tilt_deg: 0.0
    # home carriage position (>= 0.0, <= 2.0)
    prismatic_m: 0.0
  # highest pulse rate sent to the pulse board, per axis: 80 % of the firmware's 50,000 steps/s ceiling (both axes clean at it, docs/firmware.md) (> 0.0, <= 500000.0)
  max_step_rate_hz: 40000.0
# The revolute joints' velocity loop (eq. 8) and what ends an approach.
control:
  # velocity loop rate (>= 10.0, <= 2000.0)
  rate_hz: 200.0
  # lyapunov (eq. 8), open_loop (eq. 9), position
  law: lyapunov
  # gain on e_y in eq. 8 (docs/control.md: why 30) (> 0.0, <= 1000.0)
  k1_per_s: 30.0
  # gain on e_z in eq. 8 (docs/control.md: why 30) (> 0.0, <= 1000.0)
  k2_per_s: 30.0
  # a servo command's latency from the host's write to the pulses changing (USB frame + the pulse board's loop); eq. 8's feed-forward is taken this plus half a period ahead, when the command acts (>= 0.0, <= 0.1)
  command_latency_s: 0.003
  # The quintic reference (eq. 3-4) from the start (y, z) to the target (y, z).
  trajectory:
    # fixed t_f in seconds, or 'fastest': the shortest t_f within the joint limits
    duration_s: fastest
    # floor for 'fastest' (> 0.0, <= 30.0)
    min_duration_s: 0.3
    # share of each joint's velocity and acceleration limits a 'fastest' reference may use; the rest is left for the feedback term of eq. 8 (docs/control.md) (> 0.0, <= 1.0)
    headroom: 0.8
  # (y, z) error under which a move has settled once t >= t_f: the reference holds at the target and the loop regulates until then (with the carriage arrived) (> 0.0, <= 0.1)
  settle_tolerance_m: 0.0005
  # (y, z) error within which a move that has not settled when settle_timeout_s runs out is still accepted (reported unsettled) (> 0.0, <= 0.1)
  tolerance_m: 0.003
  # carriage error that ends its move (> 0.0, <= 0.2)
  prismatic_tolerance_m: 0.004
  # time after t_f to settle before the move ends anyway (> 0.0, <= 30.0)
  settle_timeout_s: 1.0
  # carriage settle limit (> 0.0, <= 30.0)
  prismatic_timeout_s: 2.0
  # missed ticks in a row = fault (>= 1, <= 1000)
  max_overruns_in_row: 5
  # (y, z) error from the reference that is a fault (> 0.0, <= 1.0)
  tracking_error_limit_m: 0.05
  # feedback older than this many periods is a fault (>= 1, <= 100)
  feedback_timeout_periods: 3
# The harvest loop.
pick:
  # hold_and_return: hold the apple at the mouth and release it at home (paper); tube: the apple goes down the tube to the bin and the arm goes on to the next apple (needs the pressure sensor)
  release: hold_and_return
  # Through-tube release (release: tube): the apple down the tube, the arm on to the next.
  tube:
    # carriage pull-back from the apple after the detach (metres, toward the base): clear of the canopy, and past the stem's stretch to pull the apple off (> 0.0, <= 0.6)
    clear_m: 0.1
    # the pull clear sends the S2 this much further toward the base (metres, not past the stroke's end, with a transducer fitted): its speed falls with the distance to its goal, so it crosses the clear pose at speed instead of creeping into it; the next approach starts from wherever it then is (0: sent to the clear pose) (>= 0.0, <= 0.3)
    pull_lead_m: 0.05
    # the tube is clear once its pressure, closed, has fallen this far below its highest reading since the end of a detach that saw the separation (kPa; the apple has left the tube's end and air flows), or is below detach.held_kpa: the fall is seen as it starts, not when the lagging pressure reaches the open level (> 0.0, <= 20.0)
    open_drop_kpa: 1.5
    # from the detach's end: the tube still closed after this is a blocked tube (fault tube_blocked) (> 0.0, <= 30.0)
    transit_timeout_s: 1.5
  # Perception beside the motion (`harvestd/lookout.py`): a frame as each detach begins, detected
  # while the arm moves on. The next queue comes from it when the last runs out, so no survey waits
  # on the detector, and each target is checked against the newest such frame before its approach.
  # The arm is in those frames; the apples it stands in front of (its silhouette from its known
  # pose: the tube, an apple held at the mouth, the marker plate, each grown by `margin_m`) are
  # neither trusted nor checked there.
  lookout:
    # look as each detach begins (false: every queue from a survey at the arm's pose, the detector on the critical path)
    enabled: true
    # the tube's radius (> 0.0, <= 0.3)
    tube_radius_m: 0.03
    # the largest apple held at the mouth (> 0.0, <= 0.2)
    apple_radius_m: 0.045
    # the arm's silhouette grown by this, all round (>= 0.0, <= 0.3)
    margin_m: 0.02
    # a target's apple seen this far from where its queue had it has moved: the approach goes to where it is now (within planner.merge_distance_m it is the same apple; none there, it is gone and passed over) (> 0.0, <= 0.5)
    moved_m: 0.015
  # hold_and_return: home: return the whole arm home to release (paper); stay: pan and tilt go home and the carriage stays, for a bin that rides the carriage
  release_carriage: home
  # after each approach, before the detach: off; check: measure the tube mouth by the marker, record its error and fault on a mismatch with the counters; correct: check, then a final move by the marker's error (docs/marker.md)
  measure: 'off'
  # What a marker measurement takes and what it tolerates (`pick.measure`, `harvestd measure`;
  # docs/marker.md).
  marker_check:
    # frames averaged per measurement (each frame's noise is its own) (>= 1, <= 30)
    frames: 3
    # a tube mouth by the marker this far from the counters' is a fault (marker_mismatch: steps lost, or the camera moved); home must then be declared (> 0.0, <= 0.2)
    mismatch_limit_m: 0.008
    # with a marker fitted: the marker at home, before each pick, against where it was when home was declared (same camera, same pose: calibration error cancels); off by more than home_limit_m is marker_mismatch
    home_check: true
    # home check: the tube mouth at home this far (camera frame) from the declared home's is a fault (marker_mismatch: steps lost); home must then be declared (> 0.0, <= 0.2)
    home_limit_m: 0.002
    # correct: a correction larger than this is a fault (marker_correction), not a move (> 0.0, <= 0.2)
    max_correction_m: 0.015
  # How the apple is taken off the tree once the tube mouth is on it.
  detach:
    # open_loop: vacuum for hold_s, then the return pulls (the paper's robot, which had no pressure sensor); pressure: ends when the pressure shows the apple off (needs pick.vacuum.pressure_sensor_fitted)
    mode: pressure
    # open_loop: vacuum time before the return (the paper's 1.0 s); pressure: the longest wait for the separation before the carriage pulls back (> 0.0, <= 10.0)
    hold_s: 1.0
    # pressure: wait for a seal, from the vacuum going on (it builds, and draws the apple onto the mouth), but at least seal_least_s once the mouth is at the apple (> 0.0, <= 10.0)
    seal_timeout_s: 0.6
    # pressure: the least wait for a seal once the mouth is at the apple, with the vacuum running since the approach (vacuum.on_from: approach): a seal made as the arm arrives reads seal_kpa within the hose's rise (> 0.0, <= 10.0)
    seal_least_s: 0.25
    # pressure: vacuum that means sealed (> 0.0, <= 50.0)
    seal_kpa: 6.0
    # carriage travel while pulling (> 0.0, <= 0.5)
    pull_back_m: 0.08
    # pressure: vacuum while holding (> 0.0, <= 50.0)
    held_kpa: 4.0
    # pressure: a reading this far below the highest since the vacuum went on is the dip of the apple jumping into the mouth (30x the simulated sensor's 0.05 kPa noise; the dip is 3-4 kPa) (> 0.0, <= 50.0)
    separation_dip_kpa: 1.5
    # pressure: after the dip, a rise this far above its lowest reading is the apple seated in the foam (> 0.0, <= 50.0)
    separation_rise_kpa: 1.0
    # pressure: the rise must last this long, unbroken, to end the detach (>= 0.0, <= 1.0)
    separation_hold_s: 0.02
    # pressure: a held seal lost (below held_kpa), how long to watch the fall before calling it a slip: an open tube settles at its flow's level (~1 kPa), a vacuum that has stopped goes on down below vacuum.min_running_kpa (the fault vacuum_fail) (> 0.0, <= 5.0)
    loss_judge_s: 0.3
    # extra attempts after no_seal or slipped (>= 0, <= 5)
    retries: 1
  # The shop vacuum behind the tube.
  vacuum:
    # state on any fault or stop
    safe_state: 'off'
    # a sensor reads the tube's vacuum (on the real robot: drivers.pressure_sensor, at the pulse board)
    pressure_sensor_fitted: true
    # with the vacuum on, less than this (an open tube reads ~1 kPa) means it is not running: a fault (>= 0.0, <= 20.0)
    min_running_kpa: 0.4
    # vacuum off: time for the apple to drop (> 0.0, <= 10.0)
    release_s: 0.3
    # hold_and_return: the vacuum goes off on the way home once the tube mouth, as measured (the carriage by its transducer), is within this of where it releases, so the apple drops in the last of the return instead of after it; keep it inside the catching zone at home (in the simulator, sim.vacuum.home_radius_m). 0, or no transducer: off once the arm is home (the paper's order) (>= 0.0, <= 0.2)
    release_zone_m: 0.04
    # when the vacuum goes on for a pick: approach (as the arm sets off: the tube draws the apple onto the mouth as it arrives, and the seal forms while the arm settles); detach (the paper's order: on once the arm is at the apple, the seal then waiting for the vacuum to build). Through-tube release keeps it on between the picks of a queue either way
    on_from: approach
  # Longest time each active state may take before it is a fault.
  timeouts:
    # (> 0.0, <= 120.0)
    homing_s: 10.0
    # (> 0.0, <= 120.0)
    detecting_s: 5.0
    # (> 0.0, <= 120.0)
    planning_s: 2.0
    # (> 0.0, <= 120.0)
    approaching_s: 10.0
    # (> 0.0, <= 120.0)
    detaching_s: 10.0
    # (> 0.0, <= 120.0)
    returning_s: 10.0
    # (> 0.0, <= 120.0)
    releasing_s: 5.0
    # one calibration pose: the move, the rest and the frames (harvestd calibrate) (> 0.0, <= 120.0)
    calibrating_s: 20.0
    # release: tube: the carriage clearing, the tube clear (> 0.0, <= 120.0)
    transiting_s: 5.0
  # failed picks (each with its detach retries) before an apple is left (>= 1, <= 10)
  max_attempts_per_apple: 1
  # a harvest stops after this many (>= 1, <= 100000)
  max_picks: 1000
# Stand-off, duplicate merging and the move-time model used for ordering.
planner:
  # tube mouth to apple surface at the target (metres) (>= -0.05, <= 0.1)
  standoff_m: 0.0
  # sightings closer than this are one apple (>= 0.0, <= 0.5)
  merge_distance_m: 0.04
  # pick order: shortest estimated harvest, or as detected
  order: shortest
  # mean carriage speed for the ordering's time estimate (> 0.0, <= 5.0)
  carriage_speed_m_s: 0.7
# Checks that run beside the state machine, in every state, at `rate_hz`; the feedback's staleness
# bound is the control loop's (`control.feedback_timeout_periods`).
supervisor:
  # how often the robot is checked (>= 1.0, <= 1000.0)
  rate_hz: 50.0
  # a joint this far past its limit is a fault (>= 0.0, <= 10.0)
  joint_margin_deg: 1.0
  # the carriage this far outside its stroke is a fault (>= 0.0, <= 0.5)
  carriage_margin_m: 0.02
  # a holding carriage that moves this far (air loss) (> 0.0, <= 0.5)
  carriage_drift_m: 0.02
# Which camera backend, its geometry and its depth range.
camera:
  kind: sim
  # (> 0.0, <= 120.0)
  fps: 30.0
  # Pinhole model of the colour stream (depth is aligned to it). D435i colour at 1280x720.
  intrinsics:
    # (>= 16, <= 4096)
    width_px: 1280
    # (>= 16, <= 4096)
    height_px: 720
    # (> 0.0, <= 10000.0)
    fx_px: 910.0
    # (> 0.0, <= 10000.0)
    fy_px: 910.0
    # (>= 0.0, <= 4096.0)
    cx_px: 640.0
    # (>= 0.0, <= 4096.0)
    cy_px: 360.0
  # The camera body's pose in the base frame (x forward, y left, z up; metres, degrees).
  extrinsics:
    # (>= -5.0, <= 5.0)
    x_m: -0.3
    # (>= -5.0, <= 5.0)
    y_m: 0.09
    # (>= -5.0, <= 5.0)
    z_m: 0.55
    # (>= -180.0, <= 180.0)
    roll_deg: 0.0
    # (>= -90.0, <= 90.0)
    pitch_deg: 18.0
    # (>= -180.0, <= 180.0)
    yaw_deg: 0.0
  # (> 0.0, <= 10.0)
  min_depth_m: 0.2
  # (> 0.0, <= 20.0)
  max_depth_m: 3.0
  # (> 0.0, <= 30.0)
  capture_timeout_s: 1.0
  # The simulated camera's picture (kind: sim only): foliage, background, light, depth errors.
  render:
    # free leaves scattered through the canopy volume (>= 0, <= 5000)
    leaves: 180
    # extra leaves hung around each apple, some in front of it (>= 0, <= 20)
    leaves_per_apple: 2
    # shortest leaf blade (> 0.0, <= 0.5)
    leaf_length_min_m: 0.05
    # longest leaf blade (> 0.0, <= 0.5)
    leaf_length_max_m: 0.09
    # limbs across the canopy, plus a trunk (>= 0, <= 100)
    branches: 5
    # the next tree row, a textured wall at this x (>= 0.0, <= 50.0)
    far_canopy_x_m: 2.4
    # its top; sky above (>= -10.0, <= 50.0)
    far_canopy_top_z_m: 1.4
    # the ground plane's height (>= -10.0, <= 10.0)
    ground_z_m: -1.0
    # light not from the sun, 0..1 (>= 0.0, <= 1.0)
    ambient: 0.35
    # depth noise sigma = this * z^2 (stereo: error grows with the square of the distance; 3 mm at 1 m is a D435 at 1280x720 in good light) (>= 0.0, <= 0.1)
    depth_noise_m_per_m2: 0.003
    # fraction of pixels with no depth (0), at random (>= 0.0, <= 1.0)
    depth_dropout: 0.02
    # band of missing depth around each depth discontinuity (>= 0, <= 20)
    edge_hole_px: 2
    # colour noise on the end-effector's marker plate, drawn afresh each frame: standard deviation in 0-255 levels (>= 0.0, <= 50.0)
    marker_noise_std: 3.0
# The end-effector's fiducial marker (paper, Section IV: a code on the end-effector seen by the
# RGB-D camera measured the tube's true position).
marker:
  # a marker is fixed on the end-effector
  fitted: true
  # OpenCV ArUco dictionary the marker is from
  dictionary: DICT_4X4_50
  # the marker's id in its dictionary (>= 0, <= 586)
  id: 7
  # side of the black square (the marker's outer edge) (> 0.005, <= 0.5)
  size_m: 0.08
  # white border of the plate around the black square, each side (the detector needs a light margin; the depth of the whole plate fixes its facing) (>= 0.0, <= 0.2)
  border_m: 0.02
  # plate centre along the tube axis from the mouth (>= -1.0, <= 1.0)
  x_m: -0.08
  # plate centre, tube frame y (>= -1.0, <= 1.0)
  y_m: 0.0
  # plate centre above the tube axis (>= -1.0, <= 1.0)
  z_m: 0.13
# The camera-to-base calibration from the end-effector's marker (docs/operations.md, "Calibrating
# the camera").
calibration:
  # poses the arm visits (>= 3, <= 100)
  poses: 12
  # the poses keep this far inside the pan limits (>= 0.0, <= 45.0)
  pan_margin_deg: 3.0
  # the poses keep this far inside the tilt limits (>= 0.0, <= 45.0)
  tilt_margin_deg: 3.0
  # nearest carriage position of a pose (>= 0.0, <= 2.0)
  carriage_min_m: 0.05
  # farthest carriage position of a pose (keep the tube clear of the canopy) (>= 0.0, <= 2.0)
  carriage_max_m: 0.3
  # a pose is used only if the marker's normal is within this of the camera (> 0.0, < 90.0)
  max_view_angle_deg: 60.0
  # the marker's corners keep this far inside the image (>= 0.0, <= 500.0)
  image_margin_px: 20.0
  # rest at each pose before the frame is taken, seconds (>= 0.0, <= 30.0)
  settle_s: 0.5
  # frames taken at each pose; the marker's corners are averaged over them (>= 1, <= 30)
  frames_per_pose: 4
  # also solve the marker's position on the tube (marker.x_m/y_m/z_m); its x along the tube trades with the camera's position (docs/operations.md)
  solve_marker: false
  # corner residual past which the robust (soft L1) loss grows linearly, px (> 0.0, <= 100.0)
  loss_scale_px: 1.0
  # fewer poses with the marker found is no solution (>= 3, <= 100)
  min_poses_seen: 6
  # corner residual RMS above this is refused, px (> 0.0, <= 100.0)
  max_rms_px: 1.0
  # one pose's corner RMS above this is an outlier, px (> 0.0, <= 100.0)
  max_pose_rms_px: 3.0
  # refused if the camera position's 1-sigma uncertainty exceeds this, mm (> 0.0, <= 100.0)
  max_sigma_mm: 1.0
  # refused if the camera angles' 1-sigma uncertainty exceeds this, degrees (> 0.0, <= 10.0)
  max_sigma_deg: 0.1
  # the file the result is written to, relative to the configuration file's directory (the working directory without one)
  output: calibration.yaml
# The detector and the localisation method (pixels + depth -> camera-frame point).
perception:
  # learned: the trained network (perception.learned); colour: red, round blobs (perception.colour, with masks)
  detector: learned
  # surface: robust depth over the apple's pixels, the centre from a circle fitted to its silhouette (robust to occlusion), corrected from the surface to the centre; centroid: the same from the visible pixels' centroid; paper: mean depth over the box, back-projected from the box centre
  localization: surface
  # colour detections scoring less are dropped (>= 0.0, <= 1.0)
  min_score: 0.4
  # The colour/shape detector: red, round blobs; defaults tuned on real orchard images.
  colour:
    # a blob must hold pixels at least this red (>= -1.0, <= 1.0)
    seed_redness: 0.22
    # it grows over connected pixels at least this red (>= -1.0, <= 1.0)
    grow_redness: 0.08
    # pinkest hue of apple skin (0 = red, < 0 pink) (>= -180.0, <= 0.0)
    hue_min_deg: -35.0
    # seeds are no more orange than this (>= 0.0, <= 90.0)
    seed_hue_max_deg: 12.0
    # blobs grow over pixels no more orange than this (>= 0.0, <= 90.0)
    grow_hue_max_deg: 28.0
    # darker pixels are shadow, not fruit (>= 0, <= 255)
    min_brightness: 35
    # Gaussian smoothing of the redness map (>= 0.0, <= 0.05)
    smooth_frac: 0.0025
    # opening radius: strips twigs and thin red edges (>= 0.0, <= 0.05)
    open_frac: 0.004
    # smallest apple box side (smaller blobs are dropped) (>= 0.0, <= 1.0)
    min_size_frac: 0.04
    # largest apple box side (> 0.0, <= 1.0)
    max_size_frac: 0.5
    # touching apples: distance-transform peaks at least this fraction of the largest are separate apples (>= 0.0, <= 1.0)
    split_ratio: 0.55
  # The learned detector: a small anchor-free network trained on real orchard tiles (AppleBBCH81)
  # and the simulator's frames, run by ONNX Runtime in the perception worker
  # (harvestd/perception/models/MODEL_CARD.md holds its data, recipe and measured figures).
  learned:
    # ONNX model file; null: the model shipped inside the package
    model_path: null
    # network pixels per image pixel: the image is scaled by this, padded to a multiple of 32 and run whole (the shipped model was trained at 0.75: apples must look as large as in training, 20-100 px after scaling) (> 0.05, <= 4.0)
    input_scale: 0.75
    # a heatmap peak scoring less is no apple (0..1; lower: more apples found and more false ones) (>= 0.0, <= 1.0)
    score_threshold: 0.255
    # non-maximum suppression: of two boxes overlapping more than this (intersection over union, 0..1) the lower-scoring one is dropped (> 0.0, <= 1.0)
    nms_iou: 0.5
    # non-maximum suppression: of two boxes one of which lies inside the other by this share of the smaller's area (0..1) the lower-scoring one is dropped too: the fragment of an apple a branch or a stem crosses (1: only a box wholly inside) (> 0.0, <= 1.0)
    nms_contained: 0.9
    # ONNX Runtime's intra-op threads in the perception worker (>= 1, <= 64)
    threads: 2
  # assumed apple radius: the surface-to-centre correction (> 0.0, <= 0.2)
  apple_radius_m: 0.04
  # The occlusion-robust centre (`surface` localisation): a circle of the apple's apparent radius
  # fitted to the part of the mask's outline that is the apple's own silhouette (the depth beyond
  # it is farther than the apple), not the edge of a leaf or fruit in front.
  silhouette:
    # how far outside the mask's edge to look for something nearer than the apple (beyond the band of missing depth along depth edges) (>= 1, <= 50)
    search_px: 6
    # the depth sensor's noise, sigma = this * z^2 (a D435 at 1280x720: 3 mm at 1 m); depths within 3 sigma of the apple's own range are the apple (>= 0.0, <= 0.1)
    depth_sigma_m_per_m2: 0.003
    # prior spread of the apple's true radius around apple_radius_m, as a fraction (0 = the radius is fixed); a long silhouette arc measures it (>= 0.0, <= 1.0)
    radius_spread: 0.08
    # how far inside the apple's true outline the detector's mask edge lies, pixels (the colour detector's smoothed, opened mask: 2.5 px, measured on rendered apples; 0.5 for a mask of exactly the apple's pixels) (>= 0.0, <= 20.0)
    edge_inset_px: 2.5
    # the same for a detection without a mask (the learned detector), whose pixels are the ellipse inscribed in its box: the box's edge is the apple's outline (0.5 px: on the boxes of rendered clear apples the 3-D error is 0.5 mm median, 4.1 mm at 2.5) (>= 0.0, <= 20.0)
    box_edge_inset_px: 0.5
    # the band of missing depth inside an object's outline along a depth edge, pixels: where the colour mask missed part of an apple, its outline is taken from the depth, which ends this far inside it (>= 0.0, <= 20.0)
    depth_edge_holes_px: 2.0
    # fewer silhouette pixels than this: the outline in depth is tried, then the centroid of the apple's visible pixels (>= 3, <= 10000)
    min_silhouette_px: 10
    # the silhouette must span at least this much of the outline, degrees, or the outline in depth is tried, then the centroid (>= 0.0, <= 360.0)
    min_arc_deg: 30.0
# On the wall clock perception runs in one worker process (the GIL would stall the control loop; a
# survey sends one frame at a time, so more would only idle); on virtual time it runs inline and
# the clock is charged `modeled_latency_s`.
vision:
  # virtual time charged per frame (paper: 0.3 s) (>= 0.0, <= 10.0)
  modeled_latency_s: 0.3
  # virtual time charged per frame searched for the end-effector's marker (measured: ~0.1 s of detection and pose a 1280x720 frame on 2 shared cores) (>= 0.0, <= 10.0)
  marker_latency_s: 0.1
# `sim`: the in-process simulated robot; `serial`: the boards; `emulated`: the serial code against
# emulated boards over pseudo-ttys; `firmware`: the serial code against the real firmware (the
# Uno's on simavr).
drivers:
  kind: sim
  # The Arduino Uno: step pulses, servo enables, S2 valve command, BTL6, vacuum relay.
  pulse_board:
    path: /dev/serial/by-id/usb-Arduino__www.arduino.cc__0043_00000000000000000000-if00
    # line rate, bits/s (>= 9600, <= 4000000)
    baud: 115200
    wait_ready: true
    # longest wait for READY after opening (Uno: ~2 s boot) (> 0.0, <= 30.0)
    ready_timeout_s: 2.5
    # ANALOG samples pushed, Hz (>= 0.0, <= 2000.0)
    stream_hz: 100.0
  # The Teensy: counts the step pulses (native USB: no reset on open, baud is nominal).
  counter_board:
    path: /dev/serial/by-id/usb-Teensyduino_USB_Serial_0000000-if00
    # line rate, bits/s (>= 9600, <= 4000000)
    baud: 115200
    wait_ready: false
    # longest wait for READY after opening (Uno: ~2 s boot) (> 0.0, <= 30.0)
    ready_timeout_s: 2.5
    # COUNTS samples pushed, Hz (>= 0.0, <= 2000.0)
    stream_hz: 200.0
  # Request/reply timing, retries, reconnection and the boards' watchdog.
  link:
    # per attempt (> 0.0, <= 5000.0)
    reply_timeout_ms: 25.0
    # resends after a timeout before LinkLost (>= 0, <= 10)
    retries: 2
    # HELLO and CONFIGURE, all attempts together (> 0.0, <= 30.0)
    handshake_timeout_s: 1.0
    # a board goes safe after this long without a command (>= 10, <= 10000)
    watchdog_ms: 100
    # PING sent when nothing else was sent for this long (>= 1, <= 5000)
    heartbeat_ms: 25
    # first reconnect delay (> 0.0, <= 60.0)
    backoff_initial_s: 0.1
    # reconnect delay ceiling (> 0.0, <= 600.0)
    backoff_max_s: 2.0
    # delay growth per failure (>= 1.0, <= 10.0)
    backoff_factor: 2.0
    # frames kept for the fault log (>= 1, <= 10000)
    ring_frames: 64
  # The BTL6 analog output at the pulse board, and the S2 set-point on the same scale.
  transducer:
    # below this the sensor is faulted (>= -10000.0, <= 10000.0)
    valid_min_mv: 200.0
    # above this the BTL6 is faulted (>= -10000.0, <= 10000.0)
    valid_max_mv: 9800.0
    # reading at 0 m (>= -10000.0, <= 10000.0)
    zero_mv: 500.0
    # slope, 9 V over 0.61 m (> 0.0, <= 1000000.0)
    mv_per_m: 14754.0
  # The vacuum sensor at the tube: `vacuum_kpa = (mv - zero_mv) / mv_per_kpa`.
  pressure_sensor:
    # below this the sensor is faulted (>= -10000.0, <= 10000.0)
    valid_min_mv: 200.0
    # above this the sensor is faulted (>= -10000.0, <= 10000.0)
    valid_max_mv: 4800.0
    # reading at no vacuum (>= -10000.0, <= 10000.0)
    zero_mv: 500.0
    # slope, 4 V over 100 kPa (> 0.0, <= 100000.0)
    mv_per_kpa: 40.0
  # The emulated boards of `kind: emulated` (they speak the protocol over pseudo-ttys).
  emulator:
    # pulse board's reset-on-open until READY (a Uno: ~2 s) (>= 0.0, <= 10.0)
    boot_s: 0.3
    # how often the boards advance the plant and watchdog (> 0.0, <= 0.1)
    tick_s: 0.001
    # pulse rate the emulated Uno reports and accepts (>= 1, <= 500000)
    max_step_rate_hz: 50000
  # `kind: firmware`: the Uno's own image on simavr, the counter core built for the host.
  firmware:
    # Uno image
    elf: firmware/build/pulse_board.elf
    # the simavr harness binary
    harness: firmware/build/avr_harness
    # reset-on-open until the firmware starts (a Uno: ~2 s) (>= 0.0, <= 10.0)
    boot_s: 0.3
    # how often the plant takes the AVR's pulses (> 0.0, <= 0.1)
    tick_s: 0.001
# Seed, pacing and the plant models of the simulated robot.
sim:
  # (>= 0, <= 4294967295)
  seed: 1
  # pace to the wall clock instead of virtual time
  realtime: false
  # fixed integration step of the plant (>= 1e-05, <= 0.01)
  substep_s: 0.001
  # moving the platform on to the next tree section (>= 0.0, <= 600.0)
  platform_move_s: 3.0
  # plant samples kept (>= 0, <= 10000000)
  trace_len: 20000
  # A seeded tree of apples in front of the arm (base frame, metres).
  scene:
    # apples on one tree section (>= 0, <= 500)
    apples: 14
    # canopy face nearest the arm (>= 0.0, <= 5.0)
    x_min_m: 0.8
    # (>= 0.0, <= 5.0)
    x_max_m: 1.3
    # (>= -5.0, <= 5.0)
    y_min_m: -0.3
    # (>= -5.0, <= 5.0)
    y_max_m: 0.48
    # (>= -5.0, <= 5.0)
    z_min_m: -0.3
    # (>= -5.0, <= 5.0)
    z_max_m: 0.42
    # (> 0.0, <= 0.1)
    radius_min_m: 0.035
    # (> 0.0, <= 0.1)
    radius_max_m: 0.045
    # centre-to-centre floor (>= 0.0, <= 1.0)
    min_spacing_m: 0.1
    # share of apples that sway (wind, the platform) (>= 0.0, <= 1.0)
    sway_fraction: 0.0
    # peak sway of a swayer (>= 0.0, <= 0.2)
    sway_amplitude_m: 0.01
    # pendulum frequency of the sway (>= 0.0, <= 10.0)
    sway_hz: 0.6
    # vacuum time at full seal that breaks a median stem (lab tree; field: 0.9) (> 0.0, <= 30.0)
    stem_hold_median_s: 0.4
    # log-normal spread of the stem strength (field: 0.5) (>= 0.0, <= 3.0)
    stem_hold_sigma: 0.3
  # Timing of the simulated USB-serial links (the watchdog, heartbeat and reply timeout are
  # `drivers.link`: the host configures the boards with them, simulated or real).
  link:
    # host write until the board acts on it (at least: with sim.disturbances.link_jitter, up to command_latency_spread_s more) (>= 0.0, <= 0.5)
    command_latency_s: 0.003
    # extra latency of each command, seeded, uniform in [0, this): the USB full-speed frame (1 ms) the write waits for and where in the Uno's loop pass (~0.5 ms) it lands; a command never acts before the one written ahead of it on its line (>= 0.0, <= 0.5)
    command_latency_spread_s: 0.0015
    # request until the reply is back at the host; 0: the boards stream their readings and a read returns the newest at once (>= 0.0, <= 0.5)
    read_latency_s: 0.0
  # Pulse generation on the Uno, the ClearPath following it, the gearbox after it.
  servos:
    # uno: as the firmware, pan on Timer1 (16-bit) and tilt on Timer2 (8-bit), prescalers switched; one_timer: both on one timer_bits timer at timer_prescaler
    pulse_timers: uno
    # the Uno's clock (one_timer) (> 0.0, <= 1000000000.0)
    timer_hz: 16000000.0
    # pulse timer prescaler (one_timer) (>= 1, <= 1024)
    timer_prescaler: 8
    # pulse timer width (one_timer) (>= 8, <= 32)
    timer_bits: 16
    # fastest pulse train (> 0.0, <= 500000.0)
    max_rate_hz: 50000.0
    # ClearPath's lag behind the pulse position (> 0.0, <= 1.0)
    follow_lag_s: 0.012
    # motor acceleration limit (torque, inertia) (> 0.0, <= 100000.0)
    shaft_accel_limit_rev_s2: 2000.0
    # motor speed (> 0.0, <= 10000.0)
    shaft_speed_limit_rpm: 4000.0
    # pan gearbox backlash, joint side (>= 0.0, <= 5.0)
    pan_backlash_deg: 0.1
    # tilt worm gearbox backlash, joint side (>= 0.0, <= 5.0)
    tilt_backlash_deg: 0.2
  # The pneumatic carriage on the S2 valve and its BTL6 transducer.
  carriage:
    # flow-limited speed (> 0.0, <= 10.0)
    max_speed_m_s: 1.0
    # force-limited accel (> 0.0, <= 100.0)
    max_accel_m_s2: 6.0
    # S2 set-point loop: speed per metre of error (> 0.0, <= 200.0)
    s2_gain_per_s: 8.0
    # S2 closes the valve within this of its goal (>= 0.0, <= 0.05)
    s2_deadband_m: 0.003
    # the S2's overrun past its set-point, in the direction of travel, that does not depend on speed (spool overlap, seal friction at the stop) (>= 0.0, <= 0.1)
    s2_overrun_m: 0.008
    # overrun per m/s of the leg's peak speed (the exhaust side's air cushion: the carriage's momentum compresses it past the goal); the peak speed is min(max_speed_m_s, sqrt(max_accel_m_s2 x travel)), so the overrun grows with travel and saturates beyond ~0.17 m (>= 0.0, <= 0.5)
    s2_overrun_per_speed_s: 0.005
    # uniform spread of the overrun per move (>= 0.0, <= 0.05)
    s2_overrun_spread_m: 0.0015
    # valve voltage that holds (>= -10.0, <= 10.0)
    null_v: 5.0
    # no flow within this (>= 0.0, <= 5.0)
    volts_deadband_v: 0.25
    # speed per volt beyond the dead band (> 0.0, <= 10.0)
    speed_per_volt_m_s: 0.25
    # BTL6 noise, 1 sigma (>= 0.0, <= 0.01)
    transducer_noise_m: 0.0002
    # reading step (10-bit ADC over the stroke) (>= 0.0, <= 0.01)
    transducer_resolution_m: 0.0006
    # drift without air (negative: toward the base) (>= -1.0, <= 1.0)
    air_loss_sag_m_s: -0.02
  # The shop vacuum, the tube mouth's seal on an apple, detachment and slip.
  vacuum:
    # vacuum at an open tube (>= 0.0, <= 50.0)
    open_kpa: 1.0
    # vacuum with a perfect seal (> 0.0, <= 80.0)
    sealed_kpa: 12.0
    # pressure rise (spin-up, hose) (> 0.0, <= 10.0)
    rise_tau_s: 0.15
    # pressure fall (leak, off) (> 0.0, <= 10.0)
    fall_tau_s: 0.08
    # approach error within which a seal forms (> 0.0, <= 0.2)
    capture_m: 0.02
    # seal quality at the capture distance (1 at centre) (> 0.0, <= 1.0)
    edge_quality: 0.85
    # pull on an attached apple beyond this breaks the seal (> 0.0, <= 0.5)
    stem_stretch_m: 0.03
    # vacuum time a full-stretch pull is worth to the stem (>= 0.0, <= 30.0)
    pull_credit_s: 0.8
    # leak while the detached apple seats in the mouth (>= 0.0, <= 1.0)
    detach_dip_s: 0.06
    # below this a held apple falls out (> 0.0, <= 50.0)
    hold_min_kpa: 2.5
    # hazard of a held apple slipping, good seal (>= 0.0, <= 100.0)
    slip_rate_per_s: 0.003
    # release within this of home lands in the bin (> 0.0, <= 1.0)
    home_radius_m: 0.06
    # through-tube end-effector (pick.release: tube): a detached apple's travel down the tube to the bin (> 0.0, <= 10.0)
    transit_s: 0.35
    # uniform spread (+/-) of transit_s per apple (>= 0.0, <= 10.0)
    transit_spread_s: 0.1
  # The simulated OS scheduler: how late a timer wakes its task on virtual time (a seeded draw per
  # timer). Lateness = `floor_s` + an exponential of mean `mean_s` + with probability
  # `spike_probability` a uniform spike up to `spike_max_s`.
  scheduler:
    # the least lateness: the kernel's wake-up path (>= 0.0, <= 0.01)
    floor_s: 2.0e-05
    # mean of the exponential lateness beyond the floor (with the floor: p50 0.05 ms, p99 0.2 ms, a timerfd-woken loop on an unloaded Linux machine) (>= 0.0, <= 0.01)
    mean_s: 4.0e-05
    # share of wake-ups delayed by another task holding the CPU (>= 0.0, <= 1.0)
    spike_probability: 0.003
    # longest such spike (uniform from 0) (>= 0.0, <= 0.1)
    spike_max_s: 0.003
  # When the simulated camera's frames arrive, and where it truly is (a seeded error off `mount`,
  # else off the configured `camera.extrinsics`), with `sim.disturbances .camera_frames` and
  # `camera_extrinsics`.
  camera:
    # exposure to the frame at the host, at least (readout, USB transfer) (>= 0.0, <= 1.0)
    frame_latency_s: 0.015
    # mean of the seeded exponential lateness beyond frame_latency_s (>= 0.0, <= 1.0)
    late_mean_s: 0.008
    # share of frames lost on the way (capture waits for the next exposure) (>= 0.0, <= 0.5)
    drop_probability: 0.02
    # 1-sigma error of the camera's true position against camera.extrinsics, per axis (one seeded draw per world) (>= 0.0, <= 0.1)
    extrinsics_sigma_m: 0.003
    # 1-sigma error of its true roll, pitch and yaw, each (>= 0.0, <= 10.0)
    extrinsics_sigma_deg: 0.3
    # where the camera is truly mounted, before the seeded error (null: camera.extrinsics); a calibration on the simulated robot writes the camera.extrinsics it started from here, so that the camera stays put once its result is included
    mount: null
  # The switchboard of the seeded disturbances (docs/simulation.md, Disturbances): each on by
  # default at its realistic size; `enabled: false` turns them all off at once.
  disturbances:
    # false: every disturbance below is off
    enabled: true
    # timers wake late on virtual time (sim.scheduler)
    wake_jitter: true
    # commands take up to link.command_latency_spread_s more
    link_jitter: true
    # frames arrive late and some are dropped (sim.camera)
    camera_frames: true
    # the camera's true pose is off camera.extrinsics (sim.camera)
    camera_extrinsics: true
    # the S2's overrun grows with the leg's travel and speed; false: always its full-speed value (s2_overrun_m + s2_overrun_per_speed_s x max_speed_m_s)
    carriage_overrun: true
  # faults on a schedule (a YAML list): a name alone, or a mapping of its name, start_s, duration_s and parameters (docs/simulation.md)
  faults: []
# `harvestd run` and the clients that talk to it.
daemon:
  # control socket ($HARVESTD_SOCKET comes first); default $RUNTIME_DIRECTORY/control.sock, else /run/harvestd/control.sock
  socket_path: null
  # pick log (SQLite); default $STATE_DIRECTORY/picks.db, else /var/lib/harvestd/picks.db
  db_path: null
  # SQLite synchronous mode in WAL: 'normal' survives a killed process, 'full' also a power cut (one fsync per pick, done off the event loop)
  db_synchronous: full
  # longest request line; longer ones get too_large (>= 256, <= 1048576)
  request_max_bytes: 4096
  # concurrent control connections; as many again are let in for stop and e-stop only, which no limit refuses (>= 1, <= 1024)
  max_clients: 16
  # requests a second one connection is served at (a burst of as many); faster ones wait their turn. Stop and e-stop are never paced (> 0.0, <= 10000.0)
  client_rate_hz: 50.0
  # requests a second all connections together are served at: what the socket may take of the event loop the control loop runs on (> 0.0, <= 100000.0)
  total_rate_hz: 400.0
  # a connection with no request in flight, not watching events, is closed after this long (> 0.0, <= 3600.0)
  idle_timeout_s: 30.0
  # unsent replies and events per client before a slow client is dropped (>= 10, <= 100000)
  client_queue_max: 1000
  # WATCHDOG=1 every this fraction of WATCHDOG_USEC (>= 0.1, <= 0.9)
  watchdog_ping_fraction: 0.5
  # SIGTERM: longest wait for the motion to stop safely (> 0.0, <= 60.0)
  stop_timeout_s: 5.0
  # the dashboard and /metrics: HOST:PORT, or PORT on 127.0.0.1; off when null. Commands need the token the daemon writes beside the socket (http.token, 0600); on an address other than loopback reads need it too
  http: null
