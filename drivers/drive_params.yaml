# The BERT II drives' parameters: the numbers both the emulator and the controller
# need to turn current into torque and counts into SI units.
#
# Sources: the ±3000 mA amplitude limit is the paper's ("Adaptive Multi-dimensional
# Compliance Control of a Humanoid Robotic Arm with Anti-Windup Compensation"). Torque constant, gear ratio, encoder and bridge electronics of the real
# robot are NOT published: every other number here is ASSUMED, chosen to be
# plausible (brushed DC motor ~30 mN·m/A behind a ~160:1 gear gives ~4.8 N·m/A at
# the joint, so ±3 A ≈ ±14 N·m, comparable to the shoulder's gravity torque) and
# must be replaced by the lab's data sheet values on the real robot.
#
# Joint order = the model's joint order = drive node ids 1..4 by default.

joints:
  shoulder_flexion:
    node_id: 1
    torque_constant_n_m_per_a: 0.030   # assumed (motor side)
    gear_ratio: 160.0                  # assumed
    current_limit_ma: 3000             # paper: actuator amplitude limit
    encoder_counts_per_rev: 131072     # assumed 17-bit absolute joint encoder (protocol: 18-bit signed field)
    bridge:
      excitation_v: 5.0                # assumed
      sensitivity_mv_per_v: 2.0        # assumed, full bridge output at the rated torque
      rated_torque_n_m: 40.0           # assumed
      amplifier_gain: 200.0            # assumed instrumentation amplifier gain
      adc_bits: 16                     # protocol carries a signed 16-bit reading
      adc_full_scale_v: 2.5            # assumed bipolar ±2.5 V input range
  shoulder_abduction:
    node_id: 2
    torque_constant_n_m_per_a: 0.030
    gear_ratio: 160.0
    current_limit_ma: 3000
    encoder_counts_per_rev: 131072
    bridge:
      excitation_v: 5.0
      sensitivity_mv_per_v: 2.0
      rated_torque_n_m: 40.0
      amplifier_gain: 200.0
      adc_bits: 16
      adc_full_scale_v: 2.5
  humeral_rotation:
    node_id: 3
    torque_constant_n_m_per_a: 0.030
    gear_ratio: 100.0                  # assumed smaller gear on the distal joints
    current_limit_ma: 3000
    encoder_counts_per_rev: 131072
    bridge:
      excitation_v: 5.0
      sensitivity_mv_per_v: 2.0
      rated_torque_n_m: 20.0
      amplifier_gain: 200.0
      adc_bits: 16
      adc_full_scale_v: 2.5
  elbow_flexion:
    node_id: 4
    torque_constant_n_m_per_a: 0.030
    gear_ratio: 100.0
    current_limit_ma: 3000
    encoder_counts_per_rev: 131072
    bridge:
      excitation_v: 5.0
      sensitivity_mv_per_v: 2.0
      rated_torque_n_m: 20.0
      amplifier_gain: 200.0
      adc_bits: 16
      adc_full_scale_v: 2.5
