"""ROS-free simulator of the bifocal rig: world, ray-cast renderer, sensor model, scenarios."""
