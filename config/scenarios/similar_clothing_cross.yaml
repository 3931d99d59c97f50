# Two people in near-identical clothing (dark blue shirt, grey trousers) but of different
# heights (1.60 m, 1.90 m) cross in front of the robot rig: appearance alone cannot tell
# them apart, the stereo height can.
rig: {file: default, height_m: 1.2, pitch_deg: 0.0}
duration_s: 12.0
rate_hz: 10.0
lux: 500.0
seed: 3
people:
  - id: short
    texture: procedural
    clothing: {shirt: [40, 60, 140], trousers: [90, 90, 95]}
    height_m: 1.60
    waypoints: [[5.0, 3.0], [9.0, -3.0]]
    speed_mps: 1.2
    mode: back_and_forth
  - id: tall
    texture: procedural
    clothing: {shirt: [44, 62, 134], trousers: [86, 92, 96]}
    height_m: 1.90
    waypoints: [[9.0, 3.0], [5.0, -3.0]]
    speed_mps: 1.2
    mode: back_and_forth
