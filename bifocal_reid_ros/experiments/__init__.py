"""End-to-end experiments of the multipath system on the simulator (ROS-free).

``scene``: the probe person in front of the robot rig, rendered and cropped per view;
``identities``: the identity split, the trained metric and the gallery;
``distance``: rank-1 versus distance per system (DESIGN.md section 1);
``height``: stereo height error versus distance against eq. (4);
``rejection``: candidates rejected by eq. (5) and the effect on rank-1;
``report``: markdown, JSON and plots.
"""
