# The saturation / windup test: the hand is held by a stiff clamp (3000 N/m,
# 100 N·s/m) for 5 s while the reference keeps moving, then released.
controller:
  anti_windup:
    k_f_n: 40.0
    delta: 0.5
emulator:
  world:
    clamps:
      - {start_s: 4.0, duration_s: 5.0, stiffness_n_per_m: 3000.0, damping_n_s_per_m: 100.0}
