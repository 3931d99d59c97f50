"""One rclpy node per concern: declare parameters, convert messages, call the core, publish."""
import os

# One BLAS thread per node: OpenBLAS's idle workers spin, and with the graph's processes on two
# cores that spinning cost about ten times the CPU of the products themselves (reid_node's
# gallery match: 0.40 s vs 4.1 s of CPU for the same 60 matches on a loaded machine). The
# graph's parallelism comes from its processes (or the container's threads) and OpenCV.
# It must be set before numpy loads; a value in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
