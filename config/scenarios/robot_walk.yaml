# Robot mounting (1.2 m, level): one person walks straight out from 2 m to 25 m and back,
# passing through the near (fisheye), overlap (both views) and long (rectilinear) ranges.
rig: {file: default, height_m: 1.2, pitch_deg: 0.0}
duration_s: 33.0      # 2 x 23 m at 1.4 m/s
rate_hz: 10.0
lux: 500.0
seed: 1
people:
  - id: owner
    texture: procedural
    height_m: 1.75
    waypoints: [[2.0, 0.3], [25.0, 0.3]]
    speed_mps: 1.4
    mode: back_and_forth
