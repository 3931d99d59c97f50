# Security mounting (4 m, pitched 30 deg down): four people walking in front of the rig
# at different ranges, headings and heights.
rig: {file: default, height_m: 4.0, pitch_deg: 30.0}
duration_s: 20.0
rate_hz: 10.0
lux: 300.0
seed: 2
people:
  - id: a
    texture: procedural
    height_m: 1.82
    waypoints: [[4.0, 4.0], [4.0, -4.0]]
    speed_mps: 1.3
    mode: back_and_forth
  - id: b
    texture: procedural
    height_m: 1.65
    waypoints: [[12.0, -1.0], [6.0, 1.0]]
    speed_mps: 1.0
    mode: back_and_forth
  - id: c
    texture: procedural
    height_m: 1.74
    waypoints: [[9.0, 3.0], [15.0, 3.0], [15.0, -3.0], [9.0, -3.0]]
    speed_mps: 1.5
    mode: loop
  - id: d
    texture: procedural
    height_m: 1.58
    waypoints: [[7.0, -2.5]]
    speed_mps: 0.0
    mode: once
