"""PCA of a landmark population through the small Gram matrix (paper §4.1, eqs. 7–14)."""

from __future__ import annotations

import numpy as np

from igl_tubecorr._tol import tol
from igl_tubecorr.errors import TubecorrError
from igl_tubecorr.model.statismo import statismo_arrays, write_statismo


def _as_population(X):
    X = np.ascontiguousarray(X, dtype=np.float64)
    if X.ndim != 3 or X.shape[2] != 3:
        raise TubecorrError(
            f"landmarks must be an (n_shapes, n_points, 3) array; found shape {X.shape}"
        )
    if X.shape[0] < 2:
        raise TubecorrError(
            f"a shape model needs at least 2 shapes; found {X.shape[0]}"
        )
    if not np.all(np.isfinite(X)):
        raise TubecorrError("landmarks contain NaN or infinite values")
    return X


def _gram_eigen(Xc):
    """Eigenvalues (descending, clipped at 0) and vectors of ``Xc Xc^T / (n_s - 1)``.

    ``Xc (n_s, m)`` centred rows; the ``n_s - 1`` largest are returned (the
    smallest belongs to the vector of ones). ``Xc @ Xc.T`` is one symmetric
    rank-k update in the BLAS (numpy detects the transpose).
    """
    ns = Xc.shape[0]
    G = Xc @ Xc.T / (ns - 1)
    G = 0.5 * (G + G.T)
    w, Q = np.linalg.eigh(G)
    order = np.argsort(w)[::-1][: ns - 1]
    return np.clip(w[order], 0.0, None), Q[:, order]


def pca(X):
    """PCA of corresponded landmarks via the ``n_s x n_s`` Gram matrix.

    Parameters
    ----------
    X : (n_s, n_p, 3) array_like
        Landmark ``k`` of shape ``i`` is ``X[i, k]``.

    Returns
    -------
    mean : (n_p, 3) ndarray
        Mean shape (eq. 8).
    modes : (n_s - 1, n_p, 3) ndarray
        Orthonormal shape modes (eq. 12), as unit vectors of length ``3 n_p``.
    variances : (n_s - 1,) ndarray
        Mode variances **per landmark**: the eigenvalues of the shape
        covariance ``X_c^T X_c / (n_s - 1)`` (eq. 11) divided by ``n_p``,
        in descending order.
    Q : (n_s, n_s - 1) ndarray
        Right singular vectors (eigenvectors of the Gram matrix), for gradients.

    Examples
    --------
    >>> import numpy as np
    >>> X = np.zeros((3, 2, 3)); X[1, :, 0] = 1.0; X[2, :, 0] = -1.0
    >>> mean, modes, lam, _ = pca(X)
    >>> float(lam[0])
    1.0
    """
    X = _as_population(X)
    ns, n_p, _ = X.shape
    A = X.reshape(ns, -1)
    mean = A.mean(axis=0)
    Xc = A - mean
    w, Q = _gram_eigen(Xc)
    sigma = np.sqrt(w)
    modes = np.zeros((ns - 1, A.shape[1]))
    nz = sigma > sigma.max(initial=0.0) * tol.zero_mode
    if np.any(nz):
        modes[nz] = (Xc.T @ Q[:, nz] / (np.sqrt(ns - 1) * sigma[nz])).T
    return mean.reshape(n_p, 3), modes.reshape(ns - 1, n_p, 3), w / n_p, Q


def modes_for_fraction(variances, fraction=0.99):
    """Smallest number of modes whose variances reach ``fraction`` of their total.

    ``variances`` in decreasing order; 0 when the total is not positive, at
    most ``len(variances)``. A cumulative share within ``tol.mode_fraction`` below
    ``fraction`` counts as reaching it (round-off in the cumulative sum).

    Examples
    --------
    >>> modes_for_fraction([6.0, 3.0, 1.0], 0.9), modes_for_fraction([0.0, 0.0])
    (2, 0)
    """
    lam = np.asarray(variances, dtype=np.float64)
    total = lam.sum()
    if total <= 0:
        return 0
    c = np.cumsum(lam) / total
    return min(int(np.searchsorted(c, fraction - tol.mode_fraction) + 1), len(lam))


class ShapeModel:
    """Point distribution model of a corresponded population (scikit-learn style).

    ``x = mean_ + sum_j b_j modes_[j]`` with orthonormal ``modes_`` and
    coefficients ``b_j ~ N(0, eigenvalues_[j])``.

    Attributes (after :meth:`fit`)
    ------------------------------
    mean_ : (n_p, 3)
    modes_ : (n_modes, n_p, 3), orthonormal as ``3 n_p`` vectors
    variances_ : (n_modes,) mode variances per landmark (compactness, MDL)
    eigenvalues_ : (n_modes,) variances of the coefficients ``b``
        (``variances_ * n_p``)
    scores_ : (n_s, n_modes) coefficients of the training shapes
    faces_ : (n_f, 3) or None, a triangulation of the landmarks if given
    """

    def __init__(self, *, faces=None):
        self.faces = faces

    def fit(self, X):
        """Fit the model to landmarks ``X`` of shape ``(n_s, n_p, 3)``; return ``self``."""
        X = _as_population(X)
        self.mean_, self.modes_, self.variances_, _ = pca(X)
        self.n_points_ = X.shape[1]
        self.eigenvalues_ = self.variances_ * self.n_points_
        self.scores_ = self.project(X)
        self.faces_ = None if self.faces is None else np.asarray(self.faces, dtype=np.int64)
        return self

    @property
    def n_modes_(self):
        return len(self.variances_)

    def n_modes_for(self, fraction=0.99):
        """Smallest number of modes whose variance reaches ``fraction`` of the total."""
        return modes_for_fraction(self.variances_, fraction)

    def reconstruct(self, b):
        """Shape(s) from mode weights ``b`` (``(m,)`` or ``(n, m)``, m <= n_modes)."""
        b = np.asarray(b, dtype=np.float64)
        single = b.ndim == 1
        b = np.atleast_2d(b)
        m = b.shape[1]
        if m > self.n_modes_:
            raise TubecorrError(f"got {m} mode weights; the model has {self.n_modes_} modes")
        out = self.mean_[None] + np.einsum("nm,mpk->npk", b, self.modes_[:m])
        return out[0] if single else out

    def project(self, X, n_modes=None):
        """Mode coefficients of corresponded shape(s) ``X`` (``(n_p,3)`` or ``(n,n_p,3)``)."""
        X = np.asarray(X, dtype=np.float64)
        single = X.ndim == 2
        X = X.reshape((-1,) + self.mean_.shape)
        m = self.n_modes_ if n_modes is None else n_modes
        b = np.einsum("npk,mpk->nm", X - self.mean_[None], self.modes_[:m])
        return b[0] if single else b

    def sample(self, n, *, n_modes=None, rng=None):
        """``n`` random shapes with ``b_j ~ N(0, eigenvalues_[j])`` (seeded by ``rng``)."""
        rng = np.random.default_rng(rng)
        m = self.n_modes_ if n_modes is None else n_modes
        b = rng.standard_normal((n, m)) * np.sqrt(self.eigenvalues_[:m])
        return self.reconstruct(b)

    def export(self, path, *, faces=None, noise_variance=0.0, names=None, parameters=None):
        """Write the model as a statismo / Scalismo HDF5 file (statismo format 0.9).

        ``pcaVariance`` holds :attr:`eigenvalues_` (eigenvalues of the sample
        covariance of the stacked shape vectors, not the per-landmark
        ``variances_``), ``pcaBasis`` the orthonormal ``modes_`` as columns and
        the representer the mean mesh with ``faces`` (default :attr:`faces_`).
        See :mod:`igl_tubecorr.model.statismo` for the layout.
        """
        faces = self.faces_ if faces is None else faces
        if faces is None:
            raise TubecorrError(
                "a statismo file stores a mesh: pass faces= (the template's triangles) or "
                "build the model with ShapeModel(faces=...)")
        mean, basis, lam, scores = statismo_arrays(
            self.mean_, self.modes_, self.eigenvalues_, self.scores_)
        data_info = {f"shape-{i}": n for i, n in enumerate(names or [])}
        params = {"n_shapes": len(self.scores_), "n_points": self.n_points_,
                  "n_modes": len(lam), **(parameters or {})}
        return write_statismo(path, mean, basis, lam, faces, noise_variance=noise_variance,
                              scores=scores, parameters=params, data_info=data_info)
