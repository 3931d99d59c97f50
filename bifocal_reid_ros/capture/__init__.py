"""Frame sources for the capture node: devices, video files, image folders."""
