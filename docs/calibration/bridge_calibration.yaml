# Bridge calibration of the joint torque sensors, written by `berthil calibrate`.
# counts = offset_counts + scale_counts_per_n_m * torque_n_m. Do not edit: the
# calibration_id is a hash of the content and the gravity parameters refer to it.
schema_version: 1
kind: bridge_calibration
robot: bert2_left_arm
created_utc: '2026-12-16T07:38:53Z'
calibration_id: 798adc0d6ff4fbc6
source:
  emulator_seed: 7
joints:
  shoulder_flexion:
    scale_counts_per_n_m: 694.379886668848
    scale_standard_error_counts_per_n_m: 0.029185195948757077
    offset_counts: 137.68540914807363
    offset_standard_error_counts: 0.04978790069622136
    scale_residual_rms_counts: 0.41802591333654804
    offset_residual_rms_counts: 0.23877377557994167
    torque_change_max_n_m: 5.4021315130905965
    torque_range_n_m: 21.084689188661777
    n_differences: 18
  shoulder_abduction:
    scale_counts_per_n_m: 596.7942710267029
    scale_standard_error_counts_per_n_m: 0.013996776790024631
    offset_counts: -198.5045705385986
    offset_standard_error_counts: 0.05608568017285417
    scale_residual_rms_counts: 0.24576097171174724
    offset_residual_rms_counts: 0.22512946050861316
    torque_change_max_n_m: 6.470039742905388
    torque_range_n_m: 20.522104613690374
    n_differences: 18
  humeral_rotation:
    scale_counts_per_n_m: 1334.615356713698
    scale_standard_error_counts_per_n_m: 0.0381667657858845
    offset_counts: -246.99969430904687
    offset_standard_error_counts: 0.05417632080066655
    scale_residual_rms_counts: 0.3655748653256825
    offset_residual_rms_counts: 0.2598203207076107
    torque_change_max_n_m: 3.612756653520134
    torque_range_n_m: 10.018589778100747
    n_differences: 18
  elbow_flexion:
    scale_counts_per_n_m: 1407.4204791304924
    scale_standard_error_counts_per_n_m: 0.01852098664945173
    offset_counts: 138.66826778628987
    offset_standard_error_counts: 0.039846349924238605
    scale_residual_rms_counts: 0.2565632621354456
    offset_residual_rms_counts: 0.1910961055547528
    torque_change_max_n_m: 5.208269585337868
    torque_range_n_m: 14.420994803186849
    n_differences: 18
fit:
  n_poses: 6
  n_readings: 24
  weights_kg:
  - 0.5
  - 1.0
  - 2.0
  warnings: []
