# Stereo height of one tracked person (rectilinear optical frame).
int32 track_id
float32 height              # over the ground plane [m], filtered over the track
float32 sigma               # standard deviation of height [m]
uint32 num_measurements     # measurements combined by the per-track filter
geometry_msgs/Point head    # head top point [m]
geometry_msgs/Point foot    # foot point [m]
float32 distance            # depth Z of the person [m]
float64[9] foot_covariance  # of foot [m^2], row-major 3x3, from the stereo precision model (eqs. 1-3)
