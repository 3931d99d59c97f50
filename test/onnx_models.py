"""Small ONNX models built with onnx.helper for the ONNX backend tests: real graphs onnxruntime runs."""
import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17


def _save(path, nodes, inputs, outputs, initializers=()) -> str:
    graph = helper.make_graph(nodes, "test", inputs, outputs, list(initializers))
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8  # readable by the onnxruntime in the lock file
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return str(path)


def image_input(shape=(1, 3, 64, 64), name="images"):
    """Declare an image input; dims may be ints or names (dynamic)."""
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, list(shape))


def constant_output_model(path, output: np.ndarray, input_shape=(1, 3, 64, 64)) -> str:
    """Write a model that outputs ``output`` whatever the image (which flows in as 0 x its max)."""
    output = np.asarray(output, np.float32)
    nodes = [helper.make_node("ReduceMax", ["images"], ["peak"], keepdims=0),
             helper.make_node("Mul", ["peak", "zero"], ["nothing"]),
             helper.make_node("Add", ["table", "nothing"], ["output0"])]
    inits = [numpy_helper.from_array(output, "table"), numpy_helper.from_array(np.float32(0.0), "zero")]
    out = helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(output.shape))
    return _save(path, nodes, [image_input(input_shape)], [out], inits)


def bright_box_model(path, size=(320, 320), rows=20, classes=(0.95, 0.01), red_only=False) -> str:
    """Write a model finding the bright pixels: YOLOv5 layout 1 x rows x (5 + C).

    Row 0 is the box of the input pixels brighter than 0.5 in every channel (the letterbox grey
    114/255 is not), or in the red channel alone (``red_only``: the channel order matters),
    objectness 0.9, class scores ``classes``; the other rows are zero.
    """
    height, width = size
    nodes, inits = [], []

    def const(name, value):
        inits.append(numpy_helper.from_array(np.asarray(value, np.float32), name))
        return name

    def op(kind, ins, out, **attrs):
        nodes.append(helper.make_node(kind, ins, [out], **attrs))
        return out

    if red_only:
        inits.append(numpy_helper.from_array(np.array(0, np.int64), "red"))
        op("Gather", ["images", "red"], "darkest", axis=1)                     # (1, H, W)
    else:
        op("ReduceMin", ["images"], "darkest", axes=[1], keepdims=0)         # (1, H, W)
    op("Greater", ["darkest", const("half", 0.5)], "bright")
    op("Cast", ["bright"], "mask", to=TensorProto.FLOAT)
    op("ReduceMax", ["mask"], "cols", axes=[1], keepdims=0)                   # (1, W)
    op("ReduceMax", ["mask"], "rows", axes=[2], keepdims=0)                   # (1, H)
    edges = {}
    for axis, profile, n in (("x", "cols", width), ("y", "rows", height)):
        idx = np.arange(n, dtype=np.float32)
        # last bright index + 1 (exclusive end) and n - first bright index
        op("ReduceMax", [op("Mul", [profile, const(f"{axis}_up", idx + 1)], f"{axis}_u")], f"{axis}1", keepdims=0)
        op("ReduceMax", [op("Mul", [profile, const(f"{axis}_down", n - idx)], f"{axis}_d")], f"{axis}_rev",
           keepdims=0)
        op("Sub", [const(f"{axis}_n", float(n)), f"{axis}_rev"], f"{axis}0")
        edges[axis] = (f"{axis}0", f"{axis}1")
    two = const("two", 2.0)
    values = []
    for axis in ("x", "y"):
        lo, hi = edges[axis]
        values.append(op("Div", [op("Add", [lo, hi], f"{axis}_sum"), two], f"c{axis}"))
    for axis in ("x", "y"):
        lo, hi = edges[axis]
        values.append(op("Sub", [hi, lo], f"size_{axis}"))
    values += [const("objectness", 0.9)] + [const(f"class{k}", c) for k, c in enumerate(classes)]
    shaped = [op("Reshape", [v, "shape1"], f"{v}_1") for v in values]
    inits.append(numpy_helper.from_array(np.array([1], np.int64), "shape1"))
    op("Concat", shaped, "row", axis=0)
    op("Reshape", ["row", "row_shape"], "row3")
    inits.append(numpy_helper.from_array(np.array([1, 1, len(values)], np.int64), "row_shape"))
    op("Concat", ["row3", const("padding", np.zeros((1, rows - 1, len(values))))], "output0", axis=1)
    out = helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, rows, len(values)])
    return _save(path, nodes, [image_input((1, 3, height, width))], [out], inits)


def embedding_model(path, size=(64, 32), dim=8, seed=0, batch="N") -> str:
    """Conv 3x3 (3 -> dim, fixed random weights) + ReLU + global average pool -> N x dim."""
    rng = np.random.default_rng(seed)
    weights = rng.normal(size=(dim, 3, 3, 3)).astype(np.float32)
    bias = rng.normal(size=dim).astype(np.float32)
    nodes = [helper.make_node("Conv", ["images", "w", "b"], ["conv"], pads=[1, 1, 1, 1]),
             helper.make_node("Relu", ["conv"], ["act"]),
             helper.make_node("GlobalAveragePool", ["act"], ["pooled"]),
             helper.make_node("Flatten", ["pooled"], ["embedding"])]
    inits = [numpy_helper.from_array(weights, "w"), numpy_helper.from_array(bias, "b")]
    out = helper.make_tensor_value_info("embedding", TensorProto.FLOAT, [batch, dim])
    return _save(path, nodes, [image_input((batch, 3, *size))], [out], inits)


def brightness_count_model(path, table: np.ndarray, input_shape=(1, 3, 64, 64)) -> str:
    """Write an end-to-end model whose count varies: the first int(10 x brightest input) rows of ``table``.

    10 x the letterbox grey 114/255 gives 4 rows, a black image none, a white one 10.
    """
    table = np.asarray(table, np.float32)
    nodes = [helper.make_node("ReduceMax", ["images"], ["peak"], keepdims=0),
             helper.make_node("Mul", ["peak", "ten"], ["scaled"]),
             helper.make_node("Cast", ["scaled"], ["count"], to=TensorProto.INT64),
             helper.make_node("Reshape", ["count", "one"], ["end"]),
             helper.make_node("Slice", ["table", "start", "end", "axis"], ["output0"])]
    inits = [numpy_helper.from_array(table, "table"), numpy_helper.from_array(np.float32(10.0), "ten"),
             numpy_helper.from_array(np.array([1], np.int64), "one"),
             numpy_helper.from_array(np.array([0], np.int64), "start"),
             numpy_helper.from_array(np.array([1], np.int64), "axis")]
    out = helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, "count", table.shape[2]])
    return _save(path, nodes, [image_input(input_shape)], [out], inits)
