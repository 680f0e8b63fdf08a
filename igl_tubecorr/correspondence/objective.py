"""The objective of both optimization stages: eq. (27) of the rigid stage, (29) of the nonrigid.

:class:`Objective` packs every shape's free parameters into one scaled
vector and returns the description length of the landmarks (eq. 15, through
:func:`igl_tubecorr.model.mdl_gradient`) plus the penalties, with its
gradient through the landmark chain (:mod:`~igl_tubecorr.correspondence.chain`).
:func:`population_mdl` is the one measure every stage is reported by.
"""

from __future__ import annotations

import numpy as np

from igl_tubecorr._geometry import angle_diff
from igl_tubecorr.correspondence.chain import (
    PopulationChain,
    check_population,
    population_landmarks,
    shape_landmarks,
    shape_vjp,
)
from igl_tubecorr.correspondence.surfaces import fit_surfaces
from igl_tubecorr.errors import FoldedReparametrizationError, OptionError, TubecorrError
from igl_tubecorr.model import mdl_gradient
from igl_tubecorr.parametrization import sample_surface

__all__ = ["Objective", "population_mdl"]


def population_mdl(shapes, states, U, *, lambda_c, grid=None, on="surface"):
    """Description length (eq. 15) of the correspondence at landmark parameters ``U``.

    The same function serves every comparison (ideal, rigid, nonrigid): it
    samples each shape at ``state.param_map(U)``, maps the points to the model
    frame and returns ``mu`` of their PCA model with per-landmark variances.

    Parameters
    ----------
    shapes : list of ParamShape
    states : list of ShapeState
    U : (n_p, 2) landmark parameters (e.g. ``bspline.uniform_parameters``)
    lambda_c : float, squared input units
    grid : CylinderGrid or (m0, m1), optional
        Surface grid for shapes that carry no fitted surface.
    on : {"surface", "mesh"}, default="surface"
        Sample the B-spline surfaces ``x~_i`` (what the optimizer sees) or the
        meshes themselves (``parametrization.sample_surface``).

    Returns
    -------
    float
    """
    U = np.ascontiguousarray(U, dtype=np.float64)
    if on == "surface":
        X = population_landmarks(fit_surfaces(shapes, grid), states, U)
    elif on == "mesh":
        check_population(shapes, states)
        X = np.stack(
            [
                st.to_model(sample_surface(s.V, s.F, s.u, st.param_map(U), height=s.height))
                for s, st in zip(shapes, states, strict=True)
            ]
        )
    else:
        raise OptionError(f"on must be 'surface' or 'mesh'; got {on!r}")
    mu, _ = mdl_gradient(X, lambda_c)
    return float(mu)


class Objective:
    """Objective (27)/(29) over a packed, scaled vector, with its gradient.

    ``f = mu(X) + alpha_tau / n_s sum_i (1 - |q_i|)^2
    + alpha_rho / n_s sum_i theta_i^T H theta_i + w_g g^2``

    with ``g`` the mean ``u0`` shift of all rhos (a global gauge: rotating
    every shape's parameters together leaves ``mu`` unchanged up to the
    landmark sampling), pinned by a small quadratic penalty.

    Per shape the packed vector holds, in this order, the free blocks among
    ``q (4)``, ``t / scale (3)``, ``phi (1)``, ``theta / theta_scale``.
    Scaling: translations are in units of ``scale`` (the
    population RMS radius); quaternions and angles in their natural units
    (a radian of motion moves a point by about one radius); rho's
    parameters in units of their knot spacing (``rho.theta_scale()``), so
    one unit is one knot interval at every level. The quaternion block is
    preconditioned: its component along the starting unit quaternion is
    stored multiplied by ``sqrt(2 alpha_tau / n_s)`` so that the stiff
    penalty has unit curvature (the objective is unchanged; without this
    L-BFGS crawls at ``alpha_tau = 1e6``). When ``phi`` is free its mean
    over shapes is held fixed by projecting the mean out of its gradient
    (the parameter-space gauge).

    With ``batch=True`` (default) and B-spline surfaces and rhos on common
    grids, the population is evaluated at once by :class:`PopulationChain`;
    the fold guard then checks the Jacobian determinant of every rho on the
    dense grid of ``fold_samples`` samples per knot interval and at the
    landmarks (as ``rho.is_one_to_one(fold_samples, U=U)``); otherwise each
    shape goes through :func:`shape_landmarks` and ``fold_check(rho)``.
    """

    def __init__(
        self,
        surfaces,
        states,
        U,
        *,
        lambda_c,
        scale,
        free,
        alpha_tau=1e6,
        alpha_rho=0.0,
        H=None,
        gauge_weight=0.0,
        fold_check=None,
        fold_samples=3,
        batch=True,
        fold_barrier=None,
    ):
        check_population(surfaces, states)
        self.surfaces = surfaces
        self.states = [s.copy() for s in states]
        self.U = np.ascontiguousarray(U, dtype=np.float64)
        self.lambda_c = float(lambda_c)
        self.scale = float(scale)
        self.free = tuple(k for k in ("q", "t", "phi", "theta") if k in set(free))
        self.alpha_tau = float(alpha_tau)
        self.alpha_rho = float(alpha_rho)
        self.H = H
        self.gauge_weight = float(gauge_weight)
        self.fold_check = fold_check
        #: ``(weight, delta)`` of the barrier against folds (batched chain only), or None
        self.fold_barrier = fold_barrier
        self.n_s = len(states)
        self.n_theta = 0
        if "theta" in self.free:
            if any(s.rho is None for s in self.states):
                raise TubecorrError("theta is free but some state has no reparametrization")
            self.n_theta = len(self.states[0].rho.theta)
            r0 = self.states[0].rho
            self.theta_scale = (
                np.asarray(r0.theta_scale(), dtype=np.float64)
                if hasattr(r0, "theta_scale")
                else np.ones(self.n_theta)
            )
        self.sizes = {"q": 4, "t": 3, "phi": 1, "theta": self.n_theta}
        # preconditioner of the quaternions: the penalty's radial curvature
        # 2 alpha_tau / n_s is scaled to 1 along each starting quaternion
        self.q_axis = np.array([s.q / np.linalg.norm(s.q) for s in self.states])
        self.q_kappa = 1.0 / np.sqrt(max(1.0, 2.0 * self.alpha_tau / self.n_s))
        self.block = sum(self.sizes[k] for k in self.free)
        self.n_evals = 0
        self.n_folds = 0
        self.last = None  # (x, f, g, mu) of the last accepted evaluation
        self._centers = np.array([s.center for s in self.states])
        self._swaps = np.array([s.swap for s in self.states], dtype=bool)
        has_rho = [s.rho is not None for s in self.states]
        self._theta0 = (
            np.array([np.asarray(s.rho.theta, dtype=np.float64) for s in self.states])
            if all(has_rho) else None
        )
        self.chain = None
        if batch and (all(has_rho) or not any(has_rho)) and PopulationChain.applies(
            surfaces, self.states
        ):
            self.chain = PopulationChain(
                surfaces, self.U,
                rho_grid=self.states[0].rho.grid if all(has_rho) else None,
                fold_samples=fold_samples if fold_check is not None else None,
            )

    # packing
    def pack(self, states=None):
        states = self.states if states is None else states
        parts = []
        for i, s in enumerate(states):
            for k in self.free:
                if k == "q":
                    a = self.q_axis[i]
                    parts.append(s.q + (1.0 / self.q_kappa - 1.0) * (a @ s.q) * a)
                elif k == "t":
                    parts.append(s.t / self.scale)
                elif k == "phi":
                    parts.append([s.phi])
                else:
                    parts.append(np.asarray(s.rho.theta, dtype=np.float64) / self.theta_scale)
        return np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts])

    def unpack(self, x):
        """States with the free blocks taken from ``x`` (copies; the fixed ones kept)."""
        x = np.asarray(x, dtype=np.float64).reshape(self.n_s, self.block)
        out = []
        for i, s0 in enumerate(self.states):
            s = s0.copy()
            o = 0
            for k in self.free:
                n = self.sizes[k]
                v = x[i, o : o + n]
                if k == "q":
                    a = self.q_axis[i]
                    s.q = v + (self.q_kappa - 1.0) * (a @ v) * a
                elif k == "t":
                    s.t = v * self.scale
                elif k == "phi":
                    s.phi = float(v[0])
                else:
                    s.rho = type(s0.rho)(s0.rho.grid, v * self.theta_scale)
                o += n
            out.append(s)
        return out

    # evaluation
    def mu(self, x):
        states = self.unpack(x)
        X = population_landmarks(self.surfaces, states, self.U)
        return mdl_gradient(X, self.lambda_c)[0]

    def _arrays(self, x):
        """Per-shape parameter arrays ``q, t, phi, theta`` (``theta`` None without rho)."""
        x = np.asarray(x, dtype=np.float64).reshape(self.n_s, self.block)
        arr = {
            "q": np.array([s.q for s in self.states]),
            "t": np.array([s.t for s in self.states]),
            "phi": np.array([s.phi for s in self.states]),
            "theta": self._theta0,
        }
        o = 0
        for k in self.free:
            n = self.sizes[k]
            v = x[:, o : o + n]
            if k == "q":
                a = self.q_axis
                arr["q"] = v + (self.q_kappa - 1.0) * np.sum(a * v, axis=1, keepdims=True) * a
            elif k == "t":
                arr["t"] = v * self.scale
            elif k == "phi":
                arr["phi"] = v[:, 0].copy()
            else:
                arr["theta"] = v * self.theta_scale
            o += n
        return arr

    def _gradients_batched(self, x):
        arr = self._arrays(x)
        ch = self.chain
        if "theta" in self.free and self.fold_check is not None:
            if np.any(ch.min_jacobian_det(arr["theta"]) <= 0):
                return None
        X, cache = ch.forward(arr["q"], arr["t"], self._centers, arr["phi"], self._swaps,
                              arr["theta"])
        mu, G = mdl_gradient(X, self.lambda_c)
        gauge = 0.0
        if "theta" in self.free and self.gauge_weight > 0:
            gauge = float(np.mean(cache["disp0"]))
        gg = 2.0 * self.gauge_weight * gauge / (self.n_s * len(self.U))
        d = ch.backward(cache, G, want=self.free, gauge_grad=gg)
        return mu, gauge, arr, d

    def _gradients_per_shape(self, x):
        states = self.unpack(x)
        if "theta" in self.free and self.fold_check is not None:
            if not all(self.fold_check(s.rho) for s in states):
                return None
        caches = []
        X = np.empty((self.n_s, len(self.U), 3))
        for i, (surf, st) in enumerate(zip(self.surfaces, states, strict=True)):
            X[i], c = shape_landmarks(surf, st, self.U, derivatives=True)
            caches.append(c)
        mu, G = mdl_gradient(X, self.lambda_c)
        gauge = 0.0
        if "theta" in self.free and self.gauge_weight > 0:
            gauge = float(np.mean([
                np.mean(angle_diff(c["Wr"][:, 0] - st.phi, self.U[:, 0]))
                for c, st in zip(caches, states, strict=True)
            ]))
        d = {k: [] for k in self.free}
        for i, (c, st) in enumerate(zip(caches, states, strict=True)):
            di = shape_vjp(c, G[i], want=tuple(k for k in self.free if k != "theta"))
            for k in self.free:
                if k != "theta":
                    d[k].append(di[k])
            if "theta" in self.free:
                Gu = di["u"]
                if gauge != 0.0:
                    # d(w_g g^2)/du'_0 = 2 w_g g / (n_s n_p), chained with the same vjp
                    Gu = Gu.copy()
                    Gu[:, 0] += 2.0 * self.gauge_weight * gauge / (self.n_s * len(self.U))
                d["theta"].append(np.asarray(st.rho.vjp_theta(self.U, Gu), dtype=np.float64))
        d = {k: np.array(v, dtype=np.float64) for k, v in d.items()}
        arr = self._arrays(x)
        return mu, gauge, arr, d

    def __call__(self, x):
        self.n_evals += 1
        res = (self._gradients_batched if self.chain is not None
               else self._gradients_per_shape)(x)
        if res is None:
            self.n_folds += 1
            return self._rejected()
        mu, gauge, arr, d = res
        f = mu + self.gauge_weight * gauge * gauge
        g = np.empty((self.n_s, self.block))
        o = 0
        for k in self.free:
            n = self.sizes[k]
            if k == "q":
                q = arr["q"]
                nq = np.linalg.norm(q, axis=1)
                f += self.alpha_tau / self.n_s * float(np.sum((1.0 - nq) ** 2))
                pen = 2.0 * self.alpha_tau / self.n_s * (1.0 - nq) / nq
                gq = d["q"] - pen[:, None] * q
                a = self.q_axis
                g[:, o : o + n] = gq + (self.q_kappa - 1.0) * np.sum(
                    a * gq, axis=1, keepdims=True) * a
            elif k == "t":
                g[:, o : o + n] = d["t"] * self.scale
            elif k == "phi":
                g[:, o] = d["phi"] - np.mean(d["phi"])  # gauge: mean phi held fixed
            else:
                th = arr["theta"]
                gt = d["theta"]
                if self.fold_barrier is not None and self.chain is not None:
                    w, delta = self.fold_barrier
                    bv, bg = self.chain.fold_barrier(th, delta)
                    f += w / self.n_s * float(np.sum(bv))
                    gt = gt + w / self.n_s * bg
                if self.alpha_rho > 0 and self.H is not None:
                    Ht = np.asarray(self.H @ th.T).T
                    f += self.alpha_rho / self.n_s * float(np.sum(th * Ht))
                    gt = gt + 2.0 * self.alpha_rho / self.n_s * Ht
                g[:, o : o + n] = gt * self.theta_scale
            o += n
        g = g.ravel()
        self.last = (np.array(x, dtype=np.float64), float(f), g.copy(), float(mu))
        return float(f), g

    def motion_scales(self, x, *, n_probes=16, seed=0):
        """Units of the preconditioned variables (see :func:`minimize`), ``(len(x),)``.

        ``diag(J^T J)`` of the landmark map ``x -> X`` is estimated at ``x``
        with ``n_probes`` fixed-seed Rademacher probes ``z`` (the backward pass
        gives ``J^T z`` for every variable at once; deterministic). A
        variable's "motion" is the square root of its entry: how far a unit of
        it moves the shape's landmarks. Each shape's ``q``, ``t`` and ``phi``
        blocks are given one unit each so that their motion equals the mean
        motion of the reparametrization parameters (or, with no rho free, of
        the translations); rho's parameters keep theirs (one knot spacing).
        The quaternion's radial direction moves nothing (``R(q/|q|)``), so a
        ``q`` block's motion is the mean of its three largest entries. Units
        are clipped to ``[1e-4, 1e4]``. Populations outside the batched chain
        get ones (no preconditioning).
        """
        x = np.asarray(x, dtype=np.float64)
        if self.chain is None:
            return np.ones_like(x)
        arr = self._arrays(x)
        X, cache = self.chain.forward(arr["q"], arr["t"], self._centers, arr["phi"],
                                      self._swaps, arr["theta"])
        rng = np.random.default_rng(seed)
        diag = np.zeros((self.n_s, self.block))
        for _ in range(int(n_probes)):
            z = rng.choice([-1.0, 1.0], size=X.shape)
            d = self.chain.backward(cache, z, want=self.free)
            o = 0
            for k in self.free:
                n = self.sizes[k]
                if k == "q":
                    a = self.q_axis
                    v = d["q"] + (self.q_kappa - 1.0) * np.sum(
                        a * d["q"], axis=1, keepdims=True) * a
                elif k == "t":
                    v = d["t"] * self.scale
                elif k == "phi":
                    v = d["phi"][:, None]
                else:
                    v = d["theta"] * self.theta_scale
                diag[:, o : o + n] += v * v / n_probes
                o += n
        blocks, o = {}, 0
        for k in self.free:
            blocks[k] = slice(o, o + self.sizes[k])
            o += self.sizes[k]
        ref_key = "theta" if "theta" in blocks else "t" if "t" in blocks else None
        units = np.ones((self.n_s, self.block))
        if ref_key is None:
            return units.ravel()
        ref = float(np.mean(diag[:, blocks[ref_key]]))
        for k in ("q", "t", "phi"):
            if k not in blocks or k == ref_key:
                continue
            dk = diag[:, blocks[k]]
            m = np.sort(dk, axis=1)[:, 1:].mean(axis=1) if k == "q" else dk.mean(axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                u = np.sqrt(ref / m)
            units[:, blocks[k]] = np.clip(np.nan_to_num(u, nan=1.0, posinf=1e4), 1e-4, 1e4)[
                :, None]
        return units.ravel()

    def _rejected(self):
        """A large value with the last accepted gradient: the line search backtracks."""
        if self.last is None:
            raise FoldedReparametrizationError(
                "the starting reparametrization is not one-to-one; refine or reset rho"
            )
        _, f, g, _ = self.last
        return float(f + 1e3 * (1.0 + abs(f))), g.copy()
