"""XQDA metric learning (Liao et al., CVPR 2015) and the Euclidean / cosine baselines.

Follows the authors' MATLAB implementation: intra- and extra-class covariances of pairwise
differences are built from class sums (no pair is ever formed), lambda is added to the
intra-class covariance, and when the dimension exceeds the number of samples the data are
first expressed in an orthonormal basis of their own span (QR), which is exact because all
differences live in that span.

Differences are taken over all ordered pairs of training samples (not only cross-camera
pairs as in the authors' two-view code), so any number of cameras and images per identity
can be used.

The subspace is solved as the generalised eigenproblem ``Sigma_E w = l Sigma_I w``. Its
eigenvectors satisfy ``W^T Sigma_I W = I`` and ``W^T Sigma_E W = diag(l)``, so the kernel
``M = inv(W^T Sigma_I W) - inv(W^T Sigma_E W) = diag(1 - 1/l)`` is diagonal and positive
definite for the kept eigenvalues ``l > 1``. The learned distance is therefore a squared
Euclidean distance between embeddings ``normalise(x) @ W @ sqrt(M)``; a gallery can store
the embeddings and match by dot products.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg

DEFAULT_LAMBDA = 1e-3


def _as_features(name: str, X) -> np.ndarray:
    # float32 stays float32: gallery matrices are stored that way, and converting 10^5 rows
    # per query would cost more than the distance itself.
    X = np.asarray(X)
    if X.dtype not in (np.float32, np.float64):
        X = X.astype(np.float64)
    if X.ndim != 2 or X.shape[0] == 0 or X.shape[1] == 0:
        raise ValueError(f"{name}: expected a non-empty (N, dim) array, got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name}: contains non-finite values")
    return X


def _check_pair(probe, gallery) -> tuple[np.ndarray, np.ndarray]:
    P = _as_features("probe", probe)
    G = _as_features("gallery", gallery)
    if P.shape[1] != G.shape[1]:
        raise ValueError(f"gallery: dimension {G.shape[1]} differs from probe dimension {P.shape[1]}")
    return P, G


def squared_euclidean(probe, gallery) -> np.ndarray:
    """(P, G) squared Euclidean distances via ``|p|^2 + |g|^2 - 2 p.g`` (one matrix product)."""
    P, G = _check_pair(probe, gallery)
    d = np.sum(P * P, axis=1)[:, None] + np.sum(G * G, axis=1)[None, :] - 2.0 * (P @ G.T)
    return np.maximum(d, 0.0)  # cancellation can give tiny negatives


def euclidean_distance(probe, gallery) -> np.ndarray:
    """(P, G) Euclidean distances between raw feature rows."""
    return np.sqrt(squared_euclidean(probe, gallery))


def cosine_distance(probe, gallery) -> np.ndarray:
    """(P, G) ``1 - cos(angle)``; zero rows are treated as orthogonal to everything."""
    P, G = _check_pair(probe, gallery)
    pn = np.linalg.norm(P, axis=1, keepdims=True)
    gn = np.linalg.norm(G, axis=1, keepdims=True)
    P = np.divide(P, pn, out=np.zeros_like(P), where=pn > 0)
    G = np.divide(G, gn, out=np.zeros_like(G), where=gn > 0)
    return 1.0 - P @ G.T


def normalise_features(X, mean) -> np.ndarray:
    """Mean removal then L2 normalisation, as the LOMO/GOG papers do before XQDA."""
    X = _as_features("features", X)
    mean = np.asarray(mean, dtype=np.float64)
    if mean.ndim != 1 or mean.shape[0] != X.shape[1]:
        raise ValueError(f"features: dimension {X.shape[1]} does not match the normalisation "
                         f"mean of dimension {mean.shape}")
    X = X - mean
    norm = np.linalg.norm(X, axis=1, keepdims=True)
    return np.divide(X, norm, out=np.zeros_like(X), where=norm > 0)


def pair_covariances(X, labels) -> tuple[np.ndarray, np.ndarray]:
    """Mean outer products of differences over intra- and extra-class ordered pairs.

    With class sums ``s_k``, class sizes ``n_k`` and ``n_i`` the size of sample i's class:
    ``sum_intra (xi-xj)(xi-xj)^T = 2 X^T diag(n_i) X - 2 sum_k s_k s_k^T`` and
    ``sum_all = 2 N X^T X - 2 s s^T``; the extra-class sum is the difference.
    """
    X = _as_features("X", X)
    labels = np.asarray(labels)
    if labels.shape != (X.shape[0],):
        raise ValueError(f"labels: expected shape ({X.shape[0]},), got {labels.shape}")
    classes, inverse, counts = np.unique(labels, return_inverse=True, return_counts=True)
    n = X.shape[0]
    n_intra = int(np.sum(counts * (counts - 1)))
    n_extra = n * n - int(np.sum(counts * counts))
    if n_intra == 0:
        raise ValueError("labels: no identity has two samples, intra-class covariance undefined")
    if n_extra == 0:
        raise ValueError(f"labels: need at least two identities, got {classes.size}")
    class_sums = np.zeros((classes.size, X.shape[1]))
    np.add.at(class_sums, inverse, X)
    total = X.sum(axis=0)
    weighted_gram = (X * counts[inverse][:, None]).T @ X
    intra = 2.0 * weighted_gram - 2.0 * class_sums.T @ class_sums
    every = 2.0 * n * (X.T @ X) - 2.0 * np.outer(total, total)
    return intra / n_intra, (every - intra) / n_extra


class XqdaModel:
    """Cross-view quadratic discriminant analysis on normalised features.

    After ``fit``: ``mean`` (dim,), ``W`` (dim, r) projection, ``M`` (r, r) kernel,
    ``eigenvalues`` (r,) of the kept directions (all > 1, descending).
    """

    def __init__(self, lambda_: float = DEFAULT_LAMBDA, max_dim: int | None = None):
        if not (isinstance(lambda_, (int, float)) and lambda_ > 0):
            raise ValueError(f"lambda_: must be a positive number, got {lambda_!r}")
        if max_dim is not None and (not isinstance(max_dim, int) or max_dim < 1):
            raise ValueError(f"max_dim: must be a positive integer or None, got {max_dim!r}")
        self.lambda_ = float(lambda_)
        self.max_dim = max_dim
        self.mean: np.ndarray | None = None
        self.W: np.ndarray | None = None
        self.M: np.ndarray | None = None
        self.eigenvalues: np.ndarray | None = None

    @classmethod
    def from_arrays(cls, mean, W, M, lambda_: float = DEFAULT_LAMBDA) -> "XqdaModel":
        """Rebuild a fitted model (e.g. from a model file); checks shapes and that M is PSD."""
        model = cls(lambda_)
        mean = np.asarray(mean, dtype=np.float64)
        W = np.asarray(W, dtype=np.float64)
        M = np.asarray(M, dtype=np.float64)
        if mean.ndim != 1:
            raise ValueError(f"mean: expected a vector, got shape {mean.shape}")
        if W.ndim != 2 or W.shape[0] != mean.shape[0]:
            raise ValueError(f"W: expected shape ({mean.shape[0]}, r), got {W.shape}")
        if M.shape != (W.shape[1], W.shape[1]):
            raise ValueError(f"M: expected shape ({W.shape[1]}, {W.shape[1]}), got {M.shape}")
        model.mean, model.W, model.M = mean, W, M
        model._factor_kernel()
        return model

    @property
    def dim(self) -> int:
        """Return the input feature dimension (ValueError before ``fit``)."""
        self._check_fitted()
        return int(self.W.shape[0])

    @property
    def subspace_dim(self) -> int:
        """Return the dimension of the learned subspace (ValueError before ``fit``)."""
        self._check_fitted()
        return int(self.W.shape[1])

    def fit(self, X, labels) -> "XqdaModel":
        """Learn the XQDA subspace and metric from features ``X`` (N, d) and their person ``labels``; return self.

        ValueError when the features are unusable or no direction separates the persons.
        """
        X = _as_features("X", X)
        self.mean = X.mean(axis=0)
        Xn = normalise_features(X, self.mean)
        basis = None
        if Xn.shape[1] > Xn.shape[0]:
            # n << d (LOMO: 26 960-d): work in an orthonormal basis of the data span.
            basis, r = np.linalg.qr(Xn.T, mode="reduced")
            Xn = r.T
        sigma_i, sigma_e = pair_covariances(Xn, labels)
        sigma_i[np.diag_indices_from(sigma_i)] += self.lambda_
        values, vectors = scipy.linalg.eigh(sigma_e, sigma_i)
        order = np.argsort(values)[::-1]
        values, vectors = values[order], vectors[:, order]
        keep = int(np.sum(values > 1.0))
        if keep == 0:
            raise ValueError("labels: no direction has extra-class variance above intra-class "
                             f"variance (largest ratio {values[0]:.3g}); XQDA cannot separate them")
        if self.max_dim is not None:
            keep = min(keep, self.max_dim)
        values, vectors = values[:keep], vectors[:, :keep]
        self.W = vectors if basis is None else basis @ vectors
        self.eigenvalues = values
        # eigh normalises W^T Sigma_I W = I and W^T Sigma_E W = diag(values).
        self.M = np.diag(1.0 - 1.0 / values)
        self._factor_kernel()
        return self

    def _factor_kernel(self) -> None:
        s, u = np.linalg.eigh((self.M + self.M.T) / 2.0)
        if s.min() < -1e-9 * max(1.0, abs(s).max()):
            raise ValueError(f"M: kernel is not positive semi-definite (smallest eigenvalue {s.min():.3g})")
        self._embedding = self.W @ (u * np.sqrt(np.maximum(s, 0.0)))

    def _check_fitted(self) -> None:
        if self.W is None:
            raise ValueError("model: not fitted")

    def project(self, X) -> np.ndarray:
        """Normalised features projected onto the XQDA subspace, (N, r)."""
        self._check_fitted()
        return normalise_features(X, self.mean) @ self.W

    def embed(self, X) -> np.ndarray:
        """(N, r) vectors whose squared Euclidean distance is the XQDA distance."""
        self._check_fitted()
        return normalise_features(X, self.mean) @ self._embedding

    def distance(self, probe, gallery) -> np.ndarray:
        """(P, G) XQDA distances ``(x-z)^T W M W^T (x-z)`` between raw feature rows."""
        return squared_euclidean(self.embed(probe), self.embed(gallery))
