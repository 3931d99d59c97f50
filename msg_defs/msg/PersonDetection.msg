# One detected person in one image.
int32 TRACK_NONE = -1

int32 track_id                     # stable per view (same id in both views in the overlap); TRACK_NONE if untracked
sensor_msgs/RegionOfInterest roi   # box in the image of the array's header.frame_id
float32 score                      # detector confidence, 0..1
