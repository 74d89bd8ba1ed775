# Fig. 7, anti-windup: the hand is held by a stiff clamp (3000 N/m, 100 N·s/m) for 5 s
# while the Fig. 4 circle goes on, then released; run it again with
# --set controller.anti_windup.enabled=false for the comparison. The sensed force is not
# used (controller.estimate.f_ext_enabled: false): with it the compliant demand follows
# the clamp and nothing winds up (and a 3000 N/m contact against C_s = 20 N·s/m rings at
# ~6 Hz until the speed limit stops the arm); without it the law is a stiff position
# controller whose error grows while the reference moves on.
# Any clamp time works: the hand, released 2-6 cm from X_r, comes back at the bounded
# approach speed (controller.anti_windup.approach_speed_m_per_s) below the 250 mm/s speed
# limit (README "Experiments"; tests/test_loop.py releases it elsewhere on the circle).
controller:
  duration_s: 14.0
  estimate:
    f_ext_enabled: false
  safety:                     # room for the run without the compensator to wind up (with it,
    f_hat_bound_n: 10000.0    # ||f̂|| stays below K_f and ||K̂|| below 1): the comparison needs
    k_hat_bound_n_s_per_m: 10000.0  # to see how far they grow; the speed limit still applies
emulator:
  world:
    clamps:
      - {start_s: 4.0, duration_s: 5.0, stiffness_n_per_m: 3000.0, damping_n_s_per_m: 100.0}
