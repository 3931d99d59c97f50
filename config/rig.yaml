# Bifocal rig calibration (ROS 2 params file). camera_node serves it in CameraInfo, where every
# downstream node takes it from; nodes that need the ground plane read mounting from here.
# Per camera: model ("mei" = Mei unified omnidirectional model, "pinhole", or "equidistant" =
# Kannala-Brandt fisheye as cv2.fisheye), image size, intrinsics fx fy cx cy [px], distortion
# in OpenCV order (mei: [k1, k2, p1, p2]; pinhole: [k1, k2, p1, p2], [k1, k2, p1, p2, k3] or
# [k1, k2, p1, p2, k3, k4, k5, k6]; equidistant: [k1, k2, k3, k4]) and xi (Mei mirror
# parameter, 0 for the other models).
# fisheye_in_rectilinear: pose of the fisheye in the rectilinear optical frame,
#   X_rectilinear = R(rotation) * X_fisheye + translation; translation [m],
#   rotation as quaternion [x, y, z, w].
# mounting: height of the rig above the ground [m], pitch toward the ground [deg].
# CameraInfo published for the fisheye uses distortion_model "mei" (not a ROS standard
# model) with d = [k1, k2, p1, p2, xi] and k from fx fy cx cy; a pinhole uses "plumb_bob"
# (d = [k1, k2, p1, p2, k3]) or, with 8 coefficients, "rational_polynomial"; an equidistant
# camera "equidistant". R and P of the two CameraInfos carry the pose as in a calibrated ROS
# stereo pair (rectilinear left, fisheye right: its P holds -fx * baseline).
/**:
  ros__parameters:
    rig:
      fisheye:
        model: mei
        width: 1936
        height: 1216
        fx: 1055.8225032775936
        fy: 1055.8225032775936
        cx: 967.5
        cy: 607.5
        distortion: [-0.21284409482678, 0.1611850359530378, 0.0, 0.0]
        xi: 1.4751418713204836
        frame_id: fisheye_optical_frame
      rectilinear:
        model: pinhole
        width: 1936
        height: 1216
        fx: 853.2423208191126
        fy: 853.2423208191126
        cx: 967.5
        cy: 607.5
        distortion: [0.0, 0.0, 0.0, 0.0]
        xi: 0.0
        frame_id: rectilinear_optical_frame
      fisheye_in_rectilinear:
        translation: [0.21, 0.0, 0.0]
        rotation: [0.0, 0.0, 0.0, 1.0]
      mounting: {height_m: 1.2, pitch_deg: 0.0}
