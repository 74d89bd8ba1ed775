# The plant differs from the controller's model on purpose: links 20 % heavier
# and 0.5 kg more at the hand (the adaptive law should not need exact dynamics).
emulator:
  model_error:
    link_mass_scale: {upper_arm: 1.2, forearm: 1.2, hand: 1.2}
    link_inertia_scale: {upper_arm: 1.2, forearm: 1.2, hand: 1.2}
    payload_mass_kg: 0.5
