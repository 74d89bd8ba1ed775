# A lossy bus: 1 % of the drives' TPDO1 frames lost, 0.5 % of the commands corrupted
# (CRC broken, so the drives refuse them), one bridge stuck for 2 s.
emulator:
  faults:
    drop:
      - {kinds: [tpdo1], node_ids: [], rate: 0.01, start_s: 0.5, duration_s: null, max_frames: null}
    corrupt:
      - {kinds: [rpdo1], node_ids: [], rate: 0.005, start_s: 0.5, duration_s: null, max_frames: null, flip_bits: 1, keep_crc: false}
    bridges:
      - {node_id: 2, mode: stuck, start_s: 3.0, duration_s: 2.0}
