# Bridge calibration of the joint torque sensors, written by `berthil calibrate`.
# counts = offset_counts + scale_counts_per_n_m * torque_n_m. Do not edit: the
# calibration_id is a hash of the content and the gravity parameters refer to it.
schema_version: 2
kind: bridge_calibration
robot: bert2_left_arm
created_utc: '2026-12-16T18:10:03Z'
calibration_id: fb330fc079884904
source:
  emulator_seed: 7
  emulator_plant_id: 03e7e3cd79d2c5ba
joints:
  shoulder_flexion:
    scale_counts_per_n_m: 694.3674130755483
    scale_standard_error_counts_per_n_m: 0.03178213733213794
    offset_counts: 137.70962616248048
    offset_standard_error_counts: 0.06126019060945072
    scale_residual_rms_counts: 0.4552235699839456
    offset_residual_rms_counts: 0.2937929671597853
    torque_change_max_n_m: 5.40211814936576
    torque_range_n_m: 21.084707447797875
    n_differences: 18
  shoulder_abduction:
    scale_counts_per_n_m: 596.794825536168
    scale_standard_error_counts_per_n_m: 0.014257550895065032
    offset_counts: -198.50657658876995
    offset_standard_error_counts: 0.056963616960860816
    scale_residual_rms_counts: 0.25033918422026286
    offset_residual_rms_counts: 0.22836649445703003
    torque_change_max_n_m: 6.470024146347118
    torque_range_n_m: 20.522094899834595
    n_differences: 18
  humeral_rotation:
    scale_counts_per_n_m: 1334.6063931727674
    scale_standard_error_counts_per_n_m: 0.03563701267445257
    offset_counts: -247.00027135638274
    offset_standard_error_counts: 0.05504782733381991
    scale_residual_rms_counts: 0.3413438247895666
    offset_residual_rms_counts: 0.263999945416727
    torque_change_max_n_m: 3.6127710153349946
    torque_range_n_m: 10.018602483645047
    n_differences: 18
  elbow_flexion:
    scale_counts_per_n_m: 1407.4169980618456
    scale_standard_error_counts_per_n_m: 0.017629824827726587
    offset_counts: 138.68005543691473
    offset_standard_error_counts: 0.03973528776371794
    scale_residual_rms_counts: 0.24421816241525077
    offset_residual_rms_counts: 0.19056349538904177
    torque_change_max_n_m: 5.208268087341642
    torque_range_n_m: 14.42101135104554
    n_differences: 18
fit:
  n_poses: 6
  n_readings: 24
  weights_kg:
  - 0.5
  - 1.0
  - 2.0
  warnings: []
