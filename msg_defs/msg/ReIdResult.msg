# 2D re-id of one detection against the gallery.
int32 track_id
sensor_msgs/RegionOfInterest roi
float32 probe_height_px     # person height in the image before resampling to gallery resolution
GalleryMatch[] ranking      # best first, top-k
