"""An ONNX image model a user supplies, loaded into onnxruntime (CPU) and checked before use.

The detector (perception/onnx_detection.py) and the re-id embedding (reid/onnx_embedding.py)
both take one image tensor N x 3 x H x W (float32 or float16). ``OnnxImageModel`` refuses,
with a message naming the file and the problem, a missing file, a file onnxruntime cannot
parse as ONNX, and a model whose single input is not of rank 4 with 3 channels. The input
size comes from the model's static dimensions; a model with dynamic height or width needs it
given, and a given size that contradicts a static one is refused.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

_INPUT_TYPES = {"tensor(float)": np.float32, "tensor(float16)": np.float16}


class OnnxModelError(ValueError):
    """The ONNX file cannot be used; the message names the file and the problem."""


def _static(dim) -> int | None:
    # onnxruntime reports a dynamic dimension as its symbolic name (str) or None.
    return dim if isinstance(dim, int) and dim > 0 else None


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's content: the model's identity, independent of where it lies."""
    with path.open("rb") as stream:
        return hashlib.file_digest(stream, "sha256").hexdigest()


class OnnxImageModel:
    """A loaded N x 3 x H x W image model: ``run`` a float batch, get the outputs.

    ``input_size`` (height, width) is required when the model's are dynamic and must agree
    with static ones. Attributes: ``path``, ``sha256``, ``input_size``, ``batch`` (the
    static batch size, or None when any batch size is accepted). Raises OnnxModelError.
    """

    def __init__(self, path, input_size=None):
        if not str(path).strip():
            raise OnnxModelError("no ONNX model file given")
        self.path = Path(path).expanduser()
        if not self.path.is_file():
            raise OnnxModelError(f"ONNX model {str(self.path)!r} does not exist")
        import onnxruntime  # on use: nodes that take no ONNX model start without it
        try:
            self._session = onnxruntime.InferenceSession(str(self.path), providers=["CPUExecutionProvider"])
        except Exception as err:  # onnxruntime's pybind errors (InvalidProtobuf, Fail, ...) share no base class
            raise OnnxModelError(f"ONNX model {str(self.path)!r} cannot be loaded: it is not a valid ONNX "
                                 f"file ({str(err).strip()[:300]})") from None
        inputs = self._session.get_inputs()
        if len(inputs) != 1:
            raise OnnxModelError(f"ONNX model {str(self.path)!r} has {len(inputs)} inputs "
                                 f"({', '.join(i.name for i in inputs)}); expected one image input N x 3 x H x W")
        image = inputs[0]
        self.input_name = image.name
        shape = list(image.shape)
        if len(shape) != 4:
            raise OnnxModelError(f"ONNX model {str(self.path)!r}: input {image.name!r} has rank {len(shape)} "
                                 f"(shape {shape}); expected N x 3 x H x W")
        if _static(shape[1]) not in (None, 3):
            raise OnnxModelError(f"ONNX model {str(self.path)!r}: input {image.name!r} has {shape[1]} channels "
                                 f"(shape {shape}); expected 3 (RGB, N x 3 x H x W)")
        if image.type not in _INPUT_TYPES:
            raise OnnxModelError(f"ONNX model {str(self.path)!r}: input {image.name!r} is {image.type}; expected "
                                 f"{' or '.join(_INPUT_TYPES)}")
        self.input_dtype = _INPUT_TYPES[image.type]
        self.batch = _static(shape[0])
        self.input_size = self._size(shape[2:], input_size)
        self.output_names = [o.name for o in self._session.get_outputs()]
        self.sha256 = file_sha256(self.path)

    def _size(self, dims, given) -> tuple[int, int]:
        static = tuple(_static(d) for d in dims)
        given = None if given is None or not any(given) else tuple(int(v) for v in given)
        if given is not None and (len(given) != 2 or min(given) <= 0):
            raise OnnxModelError(f"input size {given} must be two positive integers (height, width)")
        if None not in static:
            if given is not None and given != static:
                raise OnnxModelError(f"ONNX model {str(self.path)!r} has a fixed input size {static[0]}x{static[1]} "
                                     f"(height x width); the input size given is {given[0]}x{given[1]}")
            return static
        if given is None:
            raise OnnxModelError(f"ONNX model {str(self.path)!r} has a dynamic input size {list(dims)}: give "
                                 "the input size (height, width) it was exported for")
        if any(s is not None and s != g for s, g in zip(static, given)):
            raise OnnxModelError(f"ONNX model {str(self.path)!r}: input size {given[0]}x{given[1]} contradicts "
                                 f"its static dimensions {list(dims)}")
        return given

    def run(self, batch: np.ndarray) -> list[np.ndarray]:
        """Run the model on a float N x 3 x H x W batch at ``input_size`` (cast to the input's type).

        Returns all outputs; raises OnnxModelError when onnxruntime fails on the batch.
        """
        try:
            return self._session.run(None, {self.input_name: batch.astype(self.input_dtype, copy=False)})
        except Exception as err:  # as in __init__: onnxruntime's errors share no base class
            raise OnnxModelError(f"ONNX model {str(self.path)!r} failed on a {list(batch.shape)} input: "
                                 f"{str(err).strip()[:300]}") from None
