# Let python-can's own configuration choose the interface and channel
# (~/.canrc or ~/can.conf, or CAN_INTERFACE / CAN_CHANNEL in the environment).
bus:
  interface: null
  channel: null
