# Fig. 6 of the paper: a stiffer compliance, K_s,xz = 50 N/m, C_s,xz = 30 N·s/m,
# K_s,y = 30 N/m, C_s,y = 100 N·s/m, M_s = 2 kg. Step forces for 3 cm of steady
# displacement (1.5 N along x and z, 0.9 N along y); the y axis is heavily damped
# (slow pole ~0.3 1/s), so its step lasts 20 s. Held at the Fig. 4 circle's centre.
controller:
  duration_s: 46.0
  reference:
    mass_kg: [2.0, 2.0, 2.0]
    damping_n_s_per_m: [30.0, 100.0, 30.0]
    stiffness_n_per_m: [50.0, 30.0, 50.0]
  trajectory:
    kind: hold
    center_in_base_m: [0.205, 0.46, -0.355]
calibration:
  external_force:             # a smaller dead zone than the default: 3 cm pushes are 0.1-0.5 N·m
    dead_zone_n_m: [0.005, 0.005, 0.0025, 0.0025]  # per joint, and 0.02 N·m would eat 15 % of them
emulator:
  world:
    forces:
      - {profile: step, start_s: 5.0, duration_s: 8.0, peak_force_n: [1.5, 0.0, 0.0]}
      - {profile: step, start_s: 14.0, duration_s: 20.0, peak_force_n: [0.0, -0.9, 0.0]}
      - {profile: step, start_s: 36.0, duration_s: 8.0, peak_force_n: [0.0, 0.0, 1.5]}
