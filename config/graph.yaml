# The whole bifocal re-id graph, fed by the rig simulator (bifocal_graph config/graph.yaml).
# For real cameras: drop sim.scenario and set fisheye.source / rectilinear.source.
params_files: [rig.yaml]
nodes:
  - executable: camera_node
    params: {sim.scenario: $CONFIG/scenarios/robot_walk.yaml, rate_hz: 2.0}
  # dewarp_node rectifies the overlap pair at the fisheye's scale by default (968x608,
  # f = 426.6 px): SGM on 2 cores keeps up with the pair rate; disparity_range 64 reaches
  # down to 1.4 m.
  - executable: dewarp_node
  - executable: disparity_node
    params: {roi_mode: true, disparity_range: 64}
  # The simulator's true boxes stand in for a detector: external input, tracked like detections.
  - executable: detector_node
    params: {backend: external}
    remaps: {fisheye/external/detections: fisheye/groundtruth/detections,
             rectilinear/external/detections: rectilinear/groundtruth/detections}
  - executable: reid_node
    name: reid_fisheye
    params: {view: fisheye, gallery: gallery.db}
  - executable: reid_node
    name: reid_rectilinear
    params: {view: rectilinear, gallery: gallery.db}
  - executable: height_node
  # Heights for the height rejection come from the reid nodes' gallery.
  - executable: fusion_node
    params: {owner_id: owner, gallery: gallery.db}
