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

controller:
  reference:                  # eq. (8), per axis x, y, z (values of the paper's Fig. 5)
    mass_kg: [2.0, 2.0, 2.0]
    damping_n_s_per_m: [20.0, 40.0, 20.0]
    stiffness_n_per_m: [10.0, 20.0, 10.0]
  gains:                      # eqs. (3)-(7), (12)-(16); starting points from facts.md
    lambda_per_s: [20.0, 20.0, 20.0]
    k_n_s_per_m: 5.0
    k_beta_f: [200.0, 200.0, 200.0]
    k_beta_a: [2.0, 2.0, 2.0]
    k_beta_b: [5.0, 5.0, 5.0]
    k_beta_k: [50.0, 50.0, 50.0]
    k_alpha0_per_s: 0.1
    k_alpha1_per_m: 0.0
    k_alpha2_per_n_s: 1.0
  anti_windup:                # eqs. (10), (11), (17)
    k_f_n: 40.0
    delta: 0.5
  posture:                    # eq. (9)
    gain: 1.0
    damping_n_m_s_per_rad: 3.0

emulator:                     # the MuJoCo drive emulator (berthil/emulator)
  seed: 7                     # draws the true bridge scales/offsets and the sensor noise
