# berthil defaults. Every other config file (config/experiments, config/hardware)
# and every --set key.path=value is layered on top of this one.
# Units are in the key names; paths are relative to the repository root.

model:
  mjcf_path: models/bert2_arm.xml        # the one file MuJoCo and pinocchio both load

drives:
  params_path: drivers/drive_params.yaml # torque constant, gear, encoder, bridge per joint

bus:
  interface: virtual          # python-can interface; null lets can.rc / CAN_INTERFACE decide
  channel: berthil            # python-can channel; null lets can.rc / CAN_CHANNEL decide
  bitrate_bit_per_s: 1000000  # nominal classic CAN bit rate (used by the bus-load model)
  node_ids: [1, 2, 3, 4]      # shoulder flexion, shoulder abduction, humeral rotation, elbow
  control_rate_hz: 500.0      # SYNC rate: one control cycle per SYNC
  tpdo2_every_n_syncs: 50     # slow feedback (applied current, CiA 402 statusword)
  heartbeat_producer_time_ms: 100   # object 0x1017 on each drive
  heartbeat_consumer_time_ms: 250   # object 0x1016: a heartbeat older than this is a fault
  accept_overload: false      # true: run even when the bus-load model refuses (virtual bus benchmarks)

driver:                       # the master-side drive client (berthil/driver)
  eds_path: drivers/bert2_drive.eds  # CANopen object dictionary of the drives (SDO phase)
  feedback_timeout_s: null    # real-time wait after SYNC for the cycle's TPDOs [s], below 1/bus.control_rate_hz; null = 0.75 of the period (1.5 ms at 500 Hz); lock-step ignores it
  max_missed_cycles: 3        # consecutive cycles without valid TPDO1 before a fault (Franka tolerates ~3 lost packets at 1 kHz)
  max_missed_slow: 2          # consecutive TPDO2 (due every bus.tpdo2_every_n_syncs) missing before a fault (a drive reset to other settings)
  boot_timeout_s: 2.0         # wait for every boot-up heartbeat after NMT reset communication
  sdo_timeout_s: 0.1          # one SDO response during bring-up
  enable_timeout_s: 0.5       # all drives must report operation enabled within this
  command_watchdog_time_ms: 20  # object 0x2201: a drive without a valid command this long disables; 2-25 control periods
  stop_cycles: 10             # stop(): cycles of 0 mA with enable off (20 ms at 500 Hz)
  applied_current_tolerance_ma: 100.0  # a TPDO2 applied current outside the range commanded in the window below, widened by this, is a fault (a forged command)
  applied_current_window_cycles: 3     # the last commands an applied current may reflect (the latched one, the current-loop lag); raise it for a slow current loop
  position_jump_margin_rad: 0.01  # a TPDO1 whose position moved more than max|v| x dt + this since the last one is rejected (stale or forged feedback)

controller:                   # the adaptive compliance controller (berthil/control), README "The controller"
  duration_s: 20.0            # berthil run: how long the law runs (then a controlled stop); --duration-s overrides
  reference:                  # eq. (8), per axis x, y, z (values of the paper's Fig. 5)
    mass_kg: [2.0, 2.0, 2.0]
    damping_n_s_per_m: [20.0, 40.0, 20.0]
    stiffness_n_per_m: [10.0, 20.0, 10.0]
  gains:                      # eqs. (3)-(7), (12)-(16); diagonals per axis x, y, z (README "Gains")
    lambda_per_s: [80.0, 80.0, 80.0]      # Λ: r = ė + Λe, Ẋ*_d = Ẋ_d + Λe, Ẍ*_d = Ẍ_d + Λė
    k_n_s_per_m: 40.0                     # k: fixed feedback (2k + K̂) r of eq. (3)
    k_beta_f_n_per_m: [1000.0, 1000.0, 1000.0]    # K_β1, eq. (4): f̂ (static forces: gravity the model misses, payload, friction)
    k_beta_a_kg_s2_per_m2: [2.0, 2.0, 2.0]        # K_β2, eq. (5): Â (Cartesian inertia)
    k_beta_b_kg_per_m2: [5.0, 5.0, 5.0]           # K_β3, eq. (6): B̂ (velocity terms)
    k_beta_k_kg_per_m2: [50.0, 50.0, 50.0]        # K_β4, eq. (7): K̂ (adaptive feedback gain)
    # forgetting factors, eq. (16): K_α = K_α0 + K_α1 ||Ẋ|| + K_α2 DZ(||F||), per estimate
    forgetting_f: {k_alpha0_per_s: [0.1, 0.1, 0.1], k_alpha1_per_m: [0.0, 0.0, 0.0], k_alpha2_per_n_s: [1.0, 1.0, 1.0]}
    forgetting_a: {k_alpha0_per_s: [0.1, 0.1, 0.1], k_alpha1_per_m: [0.0, 0.0, 0.0], k_alpha2_per_n_s: [1.0, 1.0, 1.0]}
    forgetting_b: {k_alpha0_per_s: [0.1, 0.1, 0.1], k_alpha1_per_m: [0.0, 0.0, 0.0], k_alpha2_per_n_s: [1.0, 1.0, 1.0]}
    forgetting_k: {k_alpha0_per_s: [0.1, 0.1, 0.1], k_alpha1_per_m: [0.0, 0.0, 0.0], k_alpha2_per_n_s: [1.0, 1.0, 1.0]}
    initial_estimates: model  # model: Â = A at the start pose, f̂ = J̄ᵀG (0 with the feed-forward below), B̂ = K̂ = 0; zero: all 0
    task_gravity_feedforward: true  # T += Jᵀ J̄ᵀ G, the model's task-space gravity outside eq. (17)'s blend; f̂ adapts
                                    # what the model misses (false: f̂ carries the weight, the paper's eq. (4))
  anti_windup:                # eqs. (10)-(17)
    enabled: true             # false: eqs. (3)-(7) alone (F̂ = F, c = 1, ‖Λe‖ unbounded), for comparison
    k_f_n: 16.0               # K_f: artificial limit on ||F||, eq. (10); keeps Jᵀ F̂ + G inside ±3000 mA for most directions (README)
    delta: 0.5                # δ of the scheduling element c, eq. (11)
    approach_speed_m_per_s: 0.05  # ‖Λe‖ bound in r and Ẋ*_d: a far-off hand returns at this speed (README "The controller"); null: none
  posture:                    # T_p of eq. (9), projected by Nᵀ = I − Jᵀ J̄ᵀ
    enabled: true
    effort_gain_rad: 2.0      # T_p = −gain ∇U_p, U_p = Gᵀ K_m⁻¹ G [N·m]; the self-motion settles in ~5 s
    activation_n_m: [14.4, 14.4, 9.0, 9.0]  # K_m diagonal: each joint's torque at its current limit
    damping_n_m_s_per_rad: 3.0              # null-space damping −D q̇ (settles the redundant motion)
    null_space_gravity: true  # + Nᵀ G: the model's gravity in the null space (the task part: gains.task_gravity_feedforward or f̂)
    limit_band_deg: 10.0      # a spring pushes a joint back when it is closer than this to a limit
    limit_stiffness_n_m_per_rad: 100.0
  estimate:                   # between the feedback and the law (berthil/loop/estimate.py)
    f_ext_enabled: true       # false: F_ext = 0 in eqs. (3) and (8) (a stiff position controller: the Fig. 7 clamp)
    f_ext_cutoff_hz: 5.0      # first-order low-pass on F_ext before eqs. (3), (8); 0 = none (unstable: README)
    compensate_link_dynamics: true  # subtract the link's (M − I_a) q̈ + V q̇ (model) from the gauges' torque with G
    acceleration_cutoff_hz: 20.0    # low-pass of the differenced joint velocity (q̈ for the above)
  safety:                     # checked by the loop every cycle; a breach is a controlled stop (README "The loop")
    joint_limit_margin_deg: 0.5           # a joint this close to a limit is a breach (checked once it has been inside)
    cartesian_speed_limit_m_per_s: 0.25   # ISO 10218 reduced speed at the tool
    f_ext_bound_n: 140.0      # |F_ext| (ISO/TS 15066 quasi-static contact, hand)
    f_hat_bound_n: 200.0      # ||f̂||
    a_hat_bound_kg: 100.0     # ||Â|| (Frobenius)
    b_hat_bound_n_s_per_m: 1000.0   # ||B̂||
    k_hat_bound_n_s_per_m: 1000.0   # ||K̂||
    stop_hold_s: 1.0          # controlled stop: hold the pose (joint hold, calibration.hold gains) this long, then disable
  trajectory:                 # X_r(t), times from the controller's start
    kind: circle_xz           # hold: stay at a point; circle_xz: Fig. 4 circle (cos in x, sin in z, constant y)
    center_in_base_m: [0.205, 0.46, -0.355]  # circle centre / hold point; null (hold only): the start position
    radius_m: 0.03
    frequency_hz: 0.2
    approach_s: 3.0           # quintic move from the start position to the path's first point
    spin_up_s: 1.0            # the circle's angular speed ramps smoothly from 0 over this time
    path_margin_deg: 3.0      # every joint must stay this far inside its limits along the path
    path_check_step_s: 0.05   # sampling of the path check (inverse kinematics with posture)

emulator:                     # the MuJoCo drive emulator (berthil/emulator); model joint order
  seed: 7                     # draws the true bridge scales/offsets and the sensor noise
  timestep_s: 0.001           # MuJoCo step; the control period must be a multiple of it
  initial_position_deg: [2.97, 45.0, 1.76, -43.65]  # at start and reset: the neutral pose
  drive:
    current_loop_time_constant_s: 0.0  # first-order current-loop lag; 0 = ideal
    coulomb_friction_n_m: [0.3, 0.3, 0.15, 0.15]  # ASSUMED drive-side friction (file has none)
    brake:                    # holding brake, engaged while a drive is disabled (not powered, fault, stopped)
      enabled: true           # false: a disabled drive lets its joint fall
      holding_torque_n_m: [20.0, 20.0, 12.0, 12.0]  # ASSUMED (nothing is published about BERT II's brakes)
  model_error:                # the emulated plant vs the model file; 1.0 and 0.0 = no error
    link_mass_scale:          # x body mass (COM kept); bodies not listed keep 1.0
      shoulder_flexion_link: 1.0
      shoulder_abduction_link: 1.0
      upper_arm: 1.0
      forearm: 1.0
      hand: 1.0
    link_inertia_scale:       # x body inertia about its COM; bodies not listed keep 1.0
      shoulder_flexion_link: 1.0
      shoulder_abduction_link: 1.0
      upper_arm: 1.0
      forearm: 1.0
      hand: 1.0
    damping_scale: [1.0, 1.0, 1.0, 1.0]   # x the file's joint damping (drive viscous friction)
    friction_scale: [1.0, 1.0, 1.0, 1.0]  # x drive.coulomb_friction_n_m
    armature_scale: [1.0, 1.0, 1.0, 1.0]  # x the file's rotor armature
    payload_mass_kg: 0.0      # unmodelled point mass at the end_effector site
  sensors:
    velocity_cutoff_hz: 100.0 # drive's low-pass on the encoder difference; null = none
    bridge:                   # strain gauges; nominal scale from drivers/drive_params.yaml
      noise_sigma_counts: 2.0       # Gaussian ADC noise per reading [counts]
      scale_spread_fraction: 0.1    # true scale = nominal x (1 + U(-0.1, 0.1)), from seed
      offset_spread_counts: 300.0   # true offset = U(-300, 300) counts, from seed
      scale_counts_per_n_m: null    # [4 values]: fixes the true scales instead
      offset_counts: null           # [4 values]: fixes the true offsets instead
  # The scripted world: lists of events, times from reset [s], vectors in the base frame,
  # duration_s null = never ends. Forces act ON the hand at the end_effector site.
  world:
    # {profile: step | ramp | pulse, start_s, duration_s, peak_force_n: [x, y, z]}
    forces: []
    # {start_s, duration_s, mass_kg}: a weight hung at the hand
    payloads: []
    # {start_s, duration_s, stiffness_n_per_m, damping_n_s_per_m}: anchor = hand at start
    clamps: []
    # {start_s, duration_s, point_in_base_m, normal_in_base, stiffness_n_per_m,
    #  damping_n_s_per_m}: half-space, normal out of the obstacle
    obstacles: []
  # --- the bus side: CANopen drive behaviour, run modes, faults (berthil/emulator/node.py)
  mode: lockstep              # lockstep: each SYNC advances the physics one control period (deterministic, faster than real time); realtime: physics paced by the clock, TPDOs on SYNC carry the latest state
  eds_path: drivers/bert2_drive.eds  # the drives' own object dictionary (SDO server, identity, parameter defaults)
  auto_operational: false     # true: drives enter OPERATIONAL by themselves after boot-up (self-starting slave); the python-can plugin sets it
  command_max_lost_frames: 1  # an RPDO1 whose alive counter skips at most this many frames still counts as valid (E2E MaxDeltaCounter - 1); a repeated counter never does
  realtime_max_catch_up_periods: 5  # realtime: a late runner steps at most this many periods at once, the rest is dropped (counted as overruns)
  truth:
    rate_hz: 100.0            # most ground-truth snapshots per second of emulator time to subscribers (truth() costs ~24 us)
  # Scripted faults; times are emulator time [s] from start (lockstep: simulated time, realtime:
  # clock time since start). node_ids: [] = every drive; duration_s null = forever; max_frames
  # null = no limit. Frame kinds: sent by the drives tpdo1, tpdo2, emcy, heartbeat, sdo_response;
  # received by the drives nmt, sync, rpdo1, sdo_request.
  faults:
    seed: 11                  # random stream of the frame faults (which frames a rate hits, which bits flip)
    # {kinds: [tpdo1], node_ids: [], rate, start_s, duration_s, max_frames}: frames lost
    drop: []
    # {kinds, node_ids, rate, start_s, duration_s, max_frames, delay_cycles, delay_s}: held back
    # by delay_cycles SYNCs or delay_s seconds (exactly one of them, the other null)
    delay: []
    # {kinds, node_ids, rate, start_s, duration_s, max_frames}: sent (or handled) twice
    duplicate: []
    # {kinds, node_ids, rate, start_s, duration_s, max_frames, flip_bits, keep_crc}: flip_bits
    # random data bits flipped; keep_crc true recomputes the E2E CRC-8, false makes it fail
    corrupt: []
    # {node_id, mode: stuck | saturated_high | saturated_low, start_s, duration_s}: silent
    bridges: []
    # {node_id, error_code, start_s}: the drive latches a fault and sends EMCY error_code
    drive_faults: []
    # {node_id, start_s}: the drive resets by itself (boot-up heartbeat, EDS defaults, switch on disabled)
    power_cycles: []
    # {node_id, start_s, duration_s}: the drive stops producing heartbeats
    heartbeat_loss: []
    # {cob_id, rate_hz, start_s, duration_s, max_frames}: a babbling node floods one identifier
    babble: []

telemetry:                    # live telemetry over Zenoh (berthil/telemetry), off the control path
  enabled: true
  robot: bert2                # key space berthil/<robot>/... (one key-expression chunk)
  zenoh:
    enabled: true             # false: no Zenoh at all (the session log is still written)
    mode: peer                # peer | client | router
    listen: ["tcp/127.0.0.1:7447"]  # a monitor on the same host connects here without config
    connect: []               # endpoints to connect to (e.g. a router)
    config_path: null         # a zenoh JSON5 file (config/zenoh/*.json5): replaces mode/listen/connect
    wait_for_subscriber_s: 0.0  # at start, wait up to this long for a subscriber of .../control
  drives_every_n_cycles: 20   # .../drives (health counters, status bits): every n-th cycle (a health snapshot takes ~20-30 us)
  truth_every_n_cycles: 10    # .../truth (emulator ground truth): every n-th cycle (the emulator takes ~15 us per snapshot)
  queue_bytes: 4194304        # loop side: records waiting for the telemetry process; beyond, when_full says
  when_full: auto             # queue full: drop (and count) the batch, or wait for the telemetry process; auto: wait in lock-step (no deadline), drop in real time
  start_timeout_s: 20.0       # the telemetry process must be up (Zenoh open, log created) within this
  process_nice: 5             # the telemetry process runs SCHED_BATCH at this nice value (0-19): it yields to the loop
  params:                     # parameter channel berthil/<robot>/params/<key.path>: OFF by default
    enabled: false            # false: no subscriber is declared, nothing received can change anything
    allowed: []               # key paths a put may ask the controller to change, e.g. controller.reference.stiffness_n_per_m

log:                          # MCAP session logs (berthil/log)
  enabled: true
  folder: sessions            # one file per session: <folder>/<UTC time>_<robot>.mcap
  chunk_size_bytes: 262144    # a chunk is closed at this uncompressed size...
  flush_interval_s: 0.5       # ...or after this long: a killed writer loses at most about this much
  compression: zstd           # zstd | lz4 | none
  joint_states_every_n_cycles: 10  # foxglove.JointStates for the 3D panel, from .../control

calibration:                  # bridge calibration, φ identification, external force (berthil/calibration)
  results_dir: results        # where berthil calibrate / identify write (YAML + PNG) and the controller reads; relative to the repository root (gitignored)
  weights_kg: [0.5, 1.0, 2.0] # weights hung at the hand in every pose (as config/experiments/calibration_weights.yaml)
  poses:                      # the held poses (berthil/calibration/poses.py)
    count: 6                  # number of poses
    margin_deg: 3.0           # every joint at least this far inside its limits (neutral abduction sits on +45°)
    grid_levels: 5            # candidate values per joint over the shrunk range
    torque_limit_fraction: 0.8  # |torque| with the heaviest weight <= this x min(drive current limit, bridge range)
    min_separation_deg: 15.0  # two chosen poses differ by more than this in some joint
  fit:                        # checks of the bridge fit (berthil/calibration/bridge.py)
    excitation_warn_n_m: [1.0, 1.0, 0.5, 0.5]  # warn when the weights change a joint's torque by less
    never_loaded_n_m: 0.05    # error (no fit) when they change it by less
    stuck_bridge_counts: 3.0  # error when a bridge's readings span at most this while its torque changes
    min_distinct_poses: 3     # error with fewer distinct poses
    distinct_pose_deg: 2.0    # poses closer than this in every joint count as one
  identification:             # φ of eq. (19) (berthil/calibration/rls.py, regressor.py)
    regressor: axial          # W(q): axial (6 terms + constant, exact for centres of mass on the link axes), monomial (12 + 1), general (36 + 1, any mass distribution)
    rls_forgetting_factor: 1.0    # λ in (0, 1]; 1 = no forgetting
    rls_initial_covariance: 1.0e+6 # P0 = this x I
    seed: 3                   # draws the excitation waypoints and the held-out validation poses
    waypoints: 20             # the excitation trajectory: slow minimum-jerk moves through this many random poses (margin_deg inside the limits), at rest at each
    max_speed_deg_per_s: 40.0 # peak joint speed of its moves
    samples_per_waypoint: 200 # at each waypoint, once at rest: this many cycles, one RLS update each (the arm at rest: no inertial torque in the gauges); 50 left φ·W(q) up to 6 mN·m off on holdout seeds (README "Experiments")
    validation_poses: 8       # held-out poses visited after the trajectory, not used for the fit
    max_condition_number: 1000.0  # refuse a stacked regressor conditioned worse than this
  external_force:             # T_ext = Dz(T_meas - φ W(q)), F_ext = J_SVD^-T T_ext (berthil/calibration/external.py)
    dead_zone_n_m: [0.01, 0.01, 0.005, 0.005]  # per-joint dead-zone half width (eq. (10) form); tuned with tools/compare_force_inverses.py: no force reported untouched, F_ext within 0.21 N at the 20 pushes (0.02: 0.40 N)
    inverse: svd              # svd (the paper's), pinv (plain pseudo-inverse) or damped
    min_singular_value_m_per_rad: 0.01  # svd: directions of J with a smaller singular value are dropped (|elbow| below ~4°, where a push along the arm is not measurable); tools/compare_force_inverses.py: 0.02 drops directions at poses 10° from straight once a push bends the elbow by 3°
    damping_m_per_rad: 0.02   # damped: rho of J^T (J J^T + rho^2 I)^-1
  hold:                       # joint-space hold of the procedures: tau = G(q) + J^T (0,0,m g) + K (q* - q) - D q'
    stiffness_n_m_per_rad: [80.0, 80.0, 50.0, 50.0]  # a 10 N push at the hand deflects the elbow ~3.5°
    damping_n_m_s_per_rad: [5.0, 5.0, 2.5, 2.5]      # about critically damped on the model's inertias: settles in ~0.3 s
  procedure:                  # how berthil calibrate / identify run the arm (berthil/calibration/procedure.py)
    max_speed_deg_per_s: 40.0 # peak joint speed of the minimum-jerk moves between held poses
    settle_speed_deg_per_s: 0.2   # at rest: over the last settle_cycles cycles every joint's angle range / their duration is at most this (0.01° over 50 ms; the drives' velocity is quantised at one encoder count per period, 1.4°/s)
    settle_cycles: 25         # the window of consecutive ok cycles judged
    settle_timeout_s: 3.0     # error (no reading) when the arm has not come to rest within this
    average_cycles: 100       # control cycles averaged per held reading
    max_retries: 2            # a reading with feedback not ok (held, degraded) is repeated at most this often, then an error
    max_tracking_error_deg: 10.0  # stop (error) when a joint is further than this from its target
    stop_hold_s: 0.5          # at the end, on an error or Ctrl-C: hold this long, then 0 mA and disable
    operator_wait_s: 15.0     # real arm with --yes: assume the operator hung / took off a weight after this long

session:                      # how the arm is run (berthil/session); lock-step needs none of it
  late_threshold_fraction: 0.25  # real time: a cycle whose SYNC goes out more than this fraction of the control period after its deadline is late (0.5 ms at 500 Hz)
  gil_switch_interval_s: 0.0002  # real time: Python's GIL switch interval while the session runs, and in berthil emulate (interpreter default 5 ms: a busy Python thread then delays the control thread's wake-up by ~4 ms, at 0.2 ms by ~0.2 ms; tools/bench_realtime.py); null = leave it
  realtime_priority: 50        # real time: SCHED_FIFO priority of the control thread (a session's emulator thread one above) and of berthil emulate's drive and TCP hub threads (as ros2_control's controller manager: 50); without permission (root, CAP_SYS_NICE, an rtprio limit) a warning and the default scheduler; null = leave them
