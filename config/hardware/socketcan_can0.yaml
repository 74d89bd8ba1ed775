# The real BERT II drives on a SocketCAN adapter at 1 Mbit/s:
# `sudo ip link set can0 type can bitrate 1000000 && sudo ip link set up can0`.
bus:
  interface: socketcan
  channel: can0
  bitrate_bit_per_s: 1000000
