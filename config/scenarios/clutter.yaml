# Robot mounting (1.2 m, level) in a cluttered street: lamp posts, bins, boxes, a wall, bushes,
# signs and a parked car, with six people at 2-25 m walking among them (some pass behind
# objects: partial occlusion). For detector evaluation (bifocal_detect_eval).
rig: {file: default, height_m: 1.2, pitch_deg: 0.0}
duration_s: 20.0
rate_hz: 10.0
lux: 500.0
seed: 7
people:
  - {id: a, texture: procedural, height_m: 1.78, waypoints: [[2.5, 1.2], [6.0, -1.5]], speed_mps: 0.8, mode: back_and_forth}
  - {id: b, texture: procedural, height_m: 1.62, waypoints: [[7.0, 3.0], [7.0, -3.0]], speed_mps: 1.0, mode: back_and_forth}
  - {id: c, texture: procedural, height_m: 1.85, waypoints: [[11.0, -4.0], [13.0, 3.0]], speed_mps: 1.2, mode: back_and_forth}
  - {id: d, texture: procedural, height_m: 1.70, waypoints: [[16.0, 2.0], [20.0, -2.0]], speed_mps: 1.1, mode: back_and_forth}
  - {id: e, texture: procedural, height_m: 1.74, waypoints: [[24.0, -3.0], [24.0, 3.0]], speed_mps: 1.0, mode: back_and_forth}
  - {id: f, texture: procedural, height_m: 1.58, waypoints: [[9.5, 0.5]], speed_mps: 0.0, mode: once}
clutter:
  - {kind: pole, position: [5.0, 2.5]}
  - {kind: pole, position: [12.0, -3.2]}
  - {kind: pole, position: [19.0, 3.5]}
  - {kind: bin, position: [4.0, -2.2]}
  - {kind: bin, position: [14.0, 1.0]}
  - {kind: box, position: [8.5, -2.0], yaw_deg: 20}
  - {kind: box, position: [3.5, 2.2], yaw_deg: -10}
  - {kind: wall, position: [28.0, 0.0], yaw_deg: 0}
  - {kind: wall, position: [15.0, -6.5], yaw_deg: 0, size: [6.0, 0.3, 1.8]}
  - {kind: bush, position: [10.0, 4.5]}
  - {kind: bush, position: [6.5, -4.0]}
  - {kind: sign, position: [17.0, -1.5]}
  - {kind: sign, position: [9.0, 2.0]}
  - {kind: car, position: [21.0, -5.0], yaw_deg: 0}
