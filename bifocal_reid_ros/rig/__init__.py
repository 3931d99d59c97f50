"""Rig geometry: camera models, the rig file, Kalibr import and CameraInfo export."""
