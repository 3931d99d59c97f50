"""Image resampling: fisheye dewarping and bifocal stereo rectification."""
