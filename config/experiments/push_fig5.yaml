# Fig. 5 of the paper: pushes and pulls on the held hand with K_s,xz = 10 N/m,
# C_s,xz = 20 N·s/m, K_s,y = 20 N/m, C_s,y = 40 N·s/m, M_s = 2 kg. Each step force is sized
# for 3 cm of steady displacement (F/K_s: 0.3 N along x and z, 0.6 N along y) and lasts
# 12 s (the slow pole of these overdamped axes is ~0.5 1/s). The hand is held at the
# Fig. 4 circle's centre, where a 3 cm move along every axis keeps each joint >= 3° inside
# its limits (the neutral pose has no room: abduction on its limit, elbow 6° from its own).
controller:
  duration_s: 44.0
  reference:
    mass_kg: [2.0, 2.0, 2.0]
    damping_n_s_per_m: [20.0, 40.0, 20.0]
    stiffness_n_per_m: [10.0, 20.0, 10.0]
  trajectory:
    kind: hold
    center_in_base_m: [0.205, 0.46, -0.355]
calibration:
  external_force:             # a smaller dead zone than the default: 3 cm pushes are 0.1-0.5 N·m
    dead_zone_n_m: [0.005, 0.005, 0.0025, 0.0025]  # per joint, and 0.02 N·m would eat 15 % of them
emulator:
  world:
    forces:
      - {profile: step, start_s: 5.0, duration_s: 12.0, peak_force_n: [0.3, 0.0, 0.0]}
      - {profile: step, start_s: 18.0, duration_s: 12.0, peak_force_n: [0.0, -0.6, 0.0]}
      - {profile: step, start_s: 31.0, duration_s: 12.0, peak_force_n: [0.0, 0.0, 0.3]}
