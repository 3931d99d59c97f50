# robot_walk.yaml under realistic conditions (sim/realism.py): the estimating side gets a
# rig with calibration error (camera_node advertises it; rendering keeps the true rig),
# the owner is an articulated walking person with hair and shoe soles whose stature is
# drawn from N(1.75, 0.07) m (replacing height_m below), and the sensor's exposure runs
# out below 1000 lx. Switch single effects off with a mapping, e.g.
# realism: {calibration: true, bodies: true, heights: false, light: true}.
rig: {file: default, height_m: 1.2, pitch_deg: 0.0}
duration_s: 33.0      # 2 x 23 m at 1.4 m/s
rate_hz: 10.0
lux: 500.0
seed: 1
realism: realistic
people:
  - id: owner
    texture: procedural
    height_m: 1.75
    waypoints: [[2.0, 0.3], [25.0, 0.3]]
    speed_mps: 1.4
    mode: back_and_forth
