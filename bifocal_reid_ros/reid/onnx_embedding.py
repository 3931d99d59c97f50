"""Re-id embedding from an ONNX file the user supplies (e.g. an OSNet export).

A feature type beside LOMO and GOG. The model takes N x 3 x H x W float RGB crops and returns
one embedding per crop (N x D, or N x D x 1 x 1). Crops are resampled to the input size (``features.extract``), taken as
``(pixel / 255 - mean) / std`` per channel (ImageNet statistics by default, as torchreid
trains) and the embeddings are L2-normalised, so cosine distance and Euclidean distance rank
alike and XQDA can be trained on top (``bifocal_train --feature onnx``).

Identity: ``settings`` holds the file's SHA-256, the input size and the normalisation; ``dim``
is the embedding dimension. A re-id model file stores them (feature_settings, input_size,
feature_dim), and a gallery's model id is built from them, so a different ONNX file is refused
by both. The file's location is not part of the identity: ``model`` (the path) is given
separately, and with ``sha256`` given the file found there must have that hash.
"""
from __future__ import annotations

import numpy as np

from ..onnx_session import OnnxImageModel, OnnxModelError
from .features import check_batch, check_size, setting_list

IMAGENET_MEAN = [0.485, 0.456, 0.406]
IMAGENET_STD = [0.229, 0.224, 0.225]


class OnnxEmbeddingExtractor:
    """Embeddings of an ONNX re-id model (see the module doc).

    Raises OnnxModelError for an unusable file or one whose hash differs from ``sha256``,
    ValueError for bad settings.
    """

    name = "onnx"
    DEFAULTS = {"model": "", "sha256": None, "input_size": None, "mean": IMAGENET_MEAN, "std": IMAGENET_STD}

    def __init__(self, model: str = "", sha256: str | None = None, input_size=None, mean=IMAGENET_MEAN,
                 std=IMAGENET_STD):
        self._model = OnnxImageModel(model, None if input_size is None else check_size(input_size, "input_size"))
        if sha256 is not None and sha256 != self._model.sha256:
            raise OnnxModelError(f"ONNX model {str(self._model.path)!r} has SHA-256 {self._model.sha256[:16]}..., "
                                 f"expected {str(sha256)[:16]}... (another ONNX file than the one the re-id "
                                 "model was made with)")
        mean = [float(v) for v in setting_list(mean, 3, "mean")]
        std = [float(v) for v in setting_list(std, 3, "std")]
        if not all(np.isfinite(mean)) or not all(np.isfinite(v) and v > 0 for v in std):
            raise ValueError(f"mean, std: expected finite values and std > 0, got {mean} and {std}")
        self.input_size = self._model.input_size
        self._mean = np.asarray(mean, np.float32).reshape(1, 3, 1, 1)
        self._std = np.asarray(std, np.float32).reshape(1, 3, 1, 1)
        self.settings = {"sha256": self._model.sha256, "input_size": list(self.input_size), "mean": mean, "std": std}
        probe = self._model.run(np.zeros((self._model.batch or 1, 3, *self.input_size), np.float32))[0]
        shape = list(probe.shape)
        if not (len(shape) == 2 or (len(shape) == 4 and shape[2:] == [1, 1])) or shape[0] != (self._model.batch or 1):
            raise OnnxModelError(f"ONNX model {str(self._model.path)!r}: output shape {shape} for a batch of "
                                 f"{self._model.batch or 1} is not one embedding per crop (N x D or N x D x 1 x 1)")
        self.dim = int(shape[1])

    def __call__(self, images: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 RGB at input_size -> (N, dim) float32 unit-length embeddings."""
        check_batch(images, self.input_size)
        tensor = (images.transpose(0, 3, 1, 2).astype(np.float32) / 255.0 - self._mean) / self._std
        step = self._model.batch or len(tensor)
        rows = []
        for start in range(0, len(tensor), step):
            chunk = tensor[start:start + step]
            if len(chunk) < step:  # a static batch size: fill the last chunk, drop what was filled
                chunk = np.concatenate([chunk, np.zeros((step - len(chunk), *chunk.shape[1:]), np.float32)])
            rows.append(self._model.run(chunk)[0].reshape(step, -1)[:min(step, len(tensor) - start)])
        out = np.concatenate(rows).astype(np.float32)
        norms = np.linalg.norm(out, axis=1, keepdims=True)
        return np.divide(out, norms, out=np.zeros_like(out), where=norms > 0)
