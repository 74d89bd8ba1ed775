# Fig. 4 of the paper: the hand tracks a circle in the X-Z plane (cosine in x, sine in z,
# constant y) at 0.2 Hz, no external force. The default experiment (these are the
# defaults, spelled out): where the circle sits and why, README "Where the Fig. 4 circle
# fits". Acceptance: RMS |X - X_r| <= 2 mm after the first 5 s.
controller:
  duration_s: 20.0
  trajectory:
    kind: circle_xz
    center_in_base_m: [0.205, 0.46, -0.355]
    radius_m: 0.03
    frequency_hz: 0.2
