# Pushes and pulls on the hand with the compliance of the paper's Fig. 5
# (K_s,xz = 10 N/m, C_s,xz = 20 N·s/m, K_s,y = 20 N/m, C_s,y = 40 N·s/m, M_s = 2 kg).
controller:
  reference:
    mass_kg: [2.0, 2.0, 2.0]
    damping_n_s_per_m: [20.0, 40.0, 20.0]
    stiffness_n_per_m: [10.0, 20.0, 10.0]
emulator:
  world:
    forces:
      - {profile: step, start_s: 2.0, duration_s: 3.0, peak_force_n: [0.0, 3.0, 0.0]}
      - {profile: ramp, start_s: 7.0, duration_s: 2.0, peak_force_n: [-4.0, 0.0, 0.0]}
      - {profile: pulse, start_s: 11.0, duration_s: 0.5, peak_force_n: [0.0, 0.0, 5.0]}
