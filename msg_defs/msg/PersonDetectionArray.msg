# Detections in one image; header copied from that image.
std_msgs/Header header
PersonDetection[] detections
