# A CAN bus between processes on one machine, without SocketCAN or vcan: the berthil-tcp
# bus, a TCP hub on 127.0.0.1 that forwards every frame to every other process on it
# (lossless, in order; README "The CAN bus"). `berthil emulate -c config/hardware/tcp_loopback.yaml`
# hosts the hub and the emulated arm; any other process joins with this profile, with
# can.Bus(interface="berthil-tcp", channel="127.0.0.1:47230") or
# `python -m can.viewer -i berthil-tcp -c 127.0.0.1:47230`. `berthil bus serve` runs a hub alone.
bus:
  interface: berthil-tcp
  channel: 127.0.0.1:47230    # the hub's host:port; another host only by choice (no authentication)
