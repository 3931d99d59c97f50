# Decided identity of one tracked person.
string PATH_NEAR = near            # dewarped fisheye only
string PATH_OVERLAP = overlap      # both views, fused, height-checked
string PATH_LONG = long            # rectilinear only

int32 track_id
string path
string person_id                   # empty when unknown
float32 confidence                 # 0..1
GalleryMatch[] ranking             # fused ranking, best first
uint32 num_rejected_by_height      # gallery candidates rejected by equation (5)
float32 height                     # [m], NaN when not measured
float32 height_sigma               # [m], NaN when not measured
geometry_msgs/Point position       # [m] in the header frame, NaN when not measured
