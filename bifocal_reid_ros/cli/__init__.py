"""Command-line tools of the bifocal rig."""
