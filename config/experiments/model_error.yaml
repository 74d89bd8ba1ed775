# The plant differs from the controller's model on purpose: links 20 % heavier
# and 0.5 kg more at the hand (the adaptive law should not need exact dynamics), on the
# Fig. 4 circle (the default trajectory). Acceptance: RMS |X - X_r| <= 4 mm after 5 s.
controller:
  duration_s: 20.0
emulator:
  model_error:
    link_mass_scale: {upper_arm: 1.2, forearm: 1.2, hand: 1.2}
    link_inertia_scale: {upper_arm: 1.2, forearm: 1.2, hand: 1.2}
    payload_mass_kg: 0.5
