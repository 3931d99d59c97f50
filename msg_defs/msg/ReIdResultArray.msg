# Re-id results of one view; header copied from the image.
std_msgs/Header header
string view                 # "fisheye" or "rectilinear"
ReIdResult[] results
