# Calibration by hanging weights (paper, sec. IV.A): the arm held at the neutral pose
# while 0.5, 1.0 and 2.0 kg hang at the hand, 2 s each with 1 s bare in between.
# The bridge readings change by Jᵀ·(0, 0, m·9.81) for each weight.
emulator:
  world:
    payloads:
      - {start_s: 1.0, duration_s: 2.0, mass_kg: 0.5}
      - {start_s: 4.0, duration_s: 2.0, mass_kg: 1.0}
      - {start_s: 7.0, duration_s: 2.0, mass_kg: 2.0}
