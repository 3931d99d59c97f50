# The whole bifocal re-id graph: the one description read by bifocal_graph and by the launch
# file (launch/bifocal_reid.launch.py). Launch arguments: `bifocal_graph config/graph.yaml
# scenario:=$PWD/config/scenarios/robot_walk.yaml` here, `ros2 launch bifocal_reid_ros
# bifocal_reid.launch.py scenario:=...` on a full install.
launch_arguments:
  rig: {default: $CONFIG/rig.yaml, description: "rig calibration (ROS params file) given to every node"}
  scenario: {default: "", description: "simulator scenario YAML to render instead of the cameras (config/scenarios/); empty = the cameras"}
  fisheye_source: {default: "0", description: "fisheye camera source (device index, /dev/videoN, video file, image folder)"}
  rectilinear_source: {default: "1", description: "rectilinear camera source"}
  gallery: {default: $DATA/gallery.db, description: "the gallery file (SQLite) shared by both reid nodes"}
  owner_id: {default: owner, description: "gallery person id followed on owner/pose"}
  detector: {default: stereo, description: "detector_node backend: stereo (stereo-guided, the rig), appearance (multi-scale HOG per image), hog (plain HOG), external (another detector's PersonDetectionArray per view)"}
  fisheye_external_detections: {default: fisheye/external/detections, description: "where the external backend reads the fisheye boxes"}
  rectilinear_external_detections: {default: rectilinear/external/detections, description: "where the external backend reads the rectilinear boxes"}
  namespace: {default: "", description: "namespace pushed onto every node and topic"}
  use_sim_time: {default: false, description: "every node on /clock (bag replay with bifocal_bag play --clock)"}
  respawn: {default: true, description: "restart a node that dies"}
namespace: $(var namespace)
params_files: [$(var rig)]
params: {use_sim_time: $(var use_sim_time)}
respawn: $(var respawn)
respawn_delay_s: 2.0
nodes:
  - executable: camera_node
    params: {sim.scenario: $(var scenario), fisheye.source: $(var fisheye_source),
             rectilinear.source: $(var rectilinear_source), rate_hz: 2.0}
  # dewarp_node rectifies the overlap pair at the fisheye's scale by default (968x608,
  # f = 426.6 px): SGM on 2 cores keeps up with the pair rate; disparity_range 64 reaches
  # down to 1.4 m.
  - executable: dewarp_node
  # disparity_node and reid_node have generic topic names (stereo_image_proc's for disparity_node),
  # mapped here onto the rig's: left is the rectilinear camera, right the fisheye.
  # Heights take the median disparity of a person's torso band, so the matcher runs its cheapest
  # mode that keeps them (README, "Speed levers"): SGBM_3WAY, no left-right check, no weighted
  # median, no hole filling (0.20x the CPU of the node defaults on these windows, heights within 4 mm).
  - executable: disparity_node
    params: {roi_mode: true, disparity_range: 64, sgbm_mode: 2, left_right_check: false, median_radius: 0,
             fill_holes: false}
    remaps: {left/image_rect: stereo/rectilinear/image_rect, left/camera_info: stereo/rectilinear/camera_info,
             right/image_rect: stereo/fisheye/image_rect, right/camera_info: stereo/fisheye/camera_info,
             disparity: stereo/disparity, points2: stereo/points2,
             left/detections: rectilinear/detections, left/raw/camera_info: rectilinear/camera_info}
  # backend external reads another detector's boxes; on the simulator those are its true boxes
  # (simulator_arguments in bifocal_reid_ros/graph.py).
  - executable: detector_node
    params: {backend: $(var detector)}
    remaps: {fisheye/external/detections: $(var fisheye_external_detections),
             rectilinear/external/detections: $(var rectilinear_external_detections)}
  # One reid_node per view; the fisheye boxes are in the dewarped near view.
  - executable: reid_node
    name: reid_fisheye
    params: {view: fisheye, gallery: $(var gallery)}
    remaps: {image: fisheye/dewarped/image, detections: fisheye/detections, reid: fisheye/reid}
  - executable: reid_node
    name: reid_rectilinear
    params: {view: rectilinear, gallery: $(var gallery)}
    remaps: {image: rectilinear/image_raw, detections: rectilinear/detections, reid: rectilinear/reid}
  - executable: height_node
  # Heights for the height rejection come from the reid nodes' gallery.
  - executable: fusion_node
    params: {owner_id: $(var owner_id), gallery: $(var gallery)}
