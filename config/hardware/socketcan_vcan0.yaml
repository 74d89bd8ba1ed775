# A Linux host with the vcan module: `sudo modprobe vcan && sudo ip link add dev vcan0
# type vcan && sudo ip link set up vcan0`; run `berthil emulate` on it in one
# terminal and the controller in another.
bus:
  interface: socketcan
  channel: vcan0
