"""XQDA: covariances, learned subspace on synthetic classes, regularisation, baselines."""
import numpy as np
import pytest
import scipy.linalg

from bifocal_reid_ros.reid.xqda import (XqdaModel, cosine_distance, euclidean_distance,
                                        normalise_features, pair_covariances)


def gaussian_classes(rng, n_ids, per_id, dim=20, offset=3.0):
    """Only dims 0 and 1 carry identity; the other dims are large per-sample noise."""
    centres = rng.normal(0.0, 1.0, size=(n_ids, 2))
    labels = np.repeat(np.arange(n_ids), per_id)
    X = rng.normal(0.0, 1.0, size=(labels.size, dim))
    X[:, :2] = centres[labels] + rng.normal(0.0, 0.05, size=(labels.size, 2))
    return X + offset, labels


def rank1(dist, probe_labels, gallery_labels):
    return float(np.mean(gallery_labels[np.argmin(dist, axis=1)] == probe_labels))


def probe_gallery(X, labels):
    first = np.r_[True, labels[1:] != labels[:-1]]
    second = np.r_[False, first[:-1]]
    return X[second], labels[second], X[first], labels[first]


def test_pair_covariances_match_brute_force_pairs():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(9, 4))
    labels = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2])
    intra, extra = pair_covariances(X, labels)
    sum_i, sum_e, n_i, n_e = np.zeros((4, 4)), np.zeros((4, 4)), 0, 0
    for i in range(9):
        for j in range(9):
            if i == j:
                continue
            d = np.outer(X[i] - X[j], X[i] - X[j])
            if labels[i] == labels[j]:
                sum_i, n_i = sum_i + d, n_i + 1
            else:
                sum_e, n_e = sum_e + d, n_e + 1
    np.testing.assert_allclose(intra, sum_i / n_i, atol=1e-12)
    np.testing.assert_allclose(extra, sum_e / n_e, atol=1e-12)


def test_subspace_aligns_with_identity_dims_and_beats_euclidean():
    rng = np.random.default_rng(0)
    X, labels = gaussian_classes(rng, n_ids=40, per_id=4)
    model = XqdaModel().fit(X, labels)
    assert np.all(model.eigenvalues > 1.0)
    assert np.all(np.diff(model.eigenvalues) <= 0)
    # Span of the two strongest directions versus span(e0, e1).
    q, _ = np.linalg.qr(model.W[:, :2])
    assert np.sum(q[:2] ** 2) / 2 > 0.9

    test_X, test_labels = gaussian_classes(rng, n_ids=30, per_id=2)
    P, pl, G, gl = probe_gallery(test_X, test_labels)
    xqda = rank1(model.distance(P, G), pl, gl)
    eucl = rank1(euclidean_distance(P, G), pl, gl)
    # Chance is 1/30; the 18 noise dims swamp Euclidean matching.
    assert eucl < 0.2
    assert xqda > eucl + 0.25


def test_span_basis_for_few_samples_equals_the_full_space_solution():
    rng = np.random.default_rng(2)
    X, labels = gaussian_classes(rng, n_ids=8, per_id=3, dim=40)  # 24 samples < 40 dims
    model = XqdaModel().fit(X, labels)
    # Reference: the generalised eigenproblem solved directly in all 40 dimensions.
    Xn = normalise_features(X, X.mean(axis=0))
    intra, extra = pair_covariances(Xn, labels)
    values, vectors = scipy.linalg.eigh(extra, intra + 1e-3 * np.eye(40))
    keep = values > 1.0
    K = vectors[:, keep] @ np.diag(1.0 - 1.0 / values[keep]) @ vectors[:, keep].T
    assert model.subspace_dim == int(np.sum(keep))
    a, b = Xn[:5], Xn[5:]
    expected = np.einsum("pgd,de,pge->pg", a[:, None] - b[None], K, a[:, None] - b[None])
    np.testing.assert_allclose(model.distance(X[:5], X[5:]), expected, rtol=1e-6, atol=1e-9)


def test_distance_is_the_mahalanobis_form_with_a_psd_diagonal_kernel():
    rng = np.random.default_rng(3)
    X, labels = gaussian_classes(rng, n_ids=20, per_id=3, dim=8)
    model = XqdaModel(max_dim=3).fit(X, labels)
    assert model.subspace_dim <= 3
    np.testing.assert_allclose(model.M, np.diag(np.diag(model.M)))
    assert np.all(np.diag(model.M) > 0)
    a, b = X[:4], X[4:9]
    na, nb = normalise_features(a, model.mean), normalise_features(b, model.mean)
    K = model.W @ model.M @ model.W.T
    expected = np.array([[(x - z) @ K @ (x - z) for z in nb] for x in na])
    np.testing.assert_allclose(model.distance(a, b), expected, atol=1e-10)


def test_lambda_keeps_a_singular_intra_covariance_solvable():
    rng = np.random.default_rng(4)
    X, labels = gaussian_classes(rng, n_ids=25, per_id=3, dim=10)
    X[:, 5] = 7.0  # constant: zero after mean removal, so both covariances are singular
    intra, extra = pair_covariances(normalise_features(X, X.mean(axis=0)), labels)
    with pytest.raises(np.linalg.LinAlgError):
        scipy.linalg.eigh(extra, intra)
    model = XqdaModel().fit(X, labels)
    assert np.all(np.isfinite(model.W)) and np.all(np.isfinite(model.M))
    assert np.all(np.isfinite(model.distance(X[:3], X[3:])))


def test_bad_training_input_is_rejected():
    X = np.random.default_rng(5).normal(size=(6, 3))
    with pytest.raises(ValueError, match="at least two identities"):
        XqdaModel().fit(X, np.zeros(6))
    with pytest.raises(ValueError, match="two samples"):
        XqdaModel().fit(X, np.arange(6))
    with pytest.raises(ValueError, match="labels"):
        XqdaModel().fit(X, np.zeros(5))
    with pytest.raises(ValueError, match="lambda_"):
        XqdaModel(lambda_=0.0)
    with pytest.raises(ValueError, match="not fitted"):
        XqdaModel().project(X)


def test_baseline_distances_on_hand_values():
    np.testing.assert_allclose(euclidean_distance([[0.0, 0.0], [1.0, 1.0]], [[3.0, 4.0]]),
                               [[5.0], [np.sqrt(13.0)]])
    np.testing.assert_allclose(cosine_distance([[1.0, 0.0], [1.0, 1.0]], [[0.0, 2.0], [2.0, 2.0]]),
                               [[1.0, 1.0 - np.sqrt(0.5)], [1.0 - np.sqrt(0.5), 0.0]], atol=1e-12)
    with pytest.raises(ValueError, match="gallery"):
        euclidean_distance(np.zeros((1, 2)), np.zeros((1, 3)))
