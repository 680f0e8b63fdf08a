"""Small test populations for the pipeline tests, and stand-ins for stages not yet landed.

The stand-ins (installed by :func:`install_standins` only for functions the
library does not provide yet) are test-only: a pass-through ``load_mesh``, a
PLY ``write_mesh``/``read_mesh`` through trimesh, a ``parametrize`` that
returns the known parametrization of the generated tubes, and an identity
``nonrigid_correspondence`` that reports every level through the callback.
"""

from __future__ import annotations

import hashlib
import importlib

import numpy as np

from igl_tubecorr.correspondence.template import cylinder_template

TWO_PI = 2 * np.pi

#: known parametrizations of the generated tubes, by the hash of their vertices
KNOWN_U = {}


def _key(V):
    return hashlib.sha1(np.ascontiguousarray(V, dtype=np.float64).tobytes()).hexdigest()


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def bumpy_tube(*, n_around=32, n_along=17, length=6.0, bump_at=0.3, bump=0.4):
    """An asymmetric tube (elliptic, with a bulge at ``bump_at`` of its length and a
    lobe on one side) on a regular grid; returns ``(V, F, u)``, outward faces."""
    U, F = cylinder_template(TWO_PI, n_around=n_around, n_along=n_along)
    s = U[:, 1] / TWO_PI
    r = 1.0 + bump * np.exp(-(((s - bump_at) / 0.12) ** 2))
    c, sn = np.cos(U[:, 0]), np.sin(U[:, 0])
    V = np.column_stack([1.5 * r * c, r * sn + 0.3 * c**2, length * s])
    return V, F, U


def posed_copies(V0, F0, u0, n, *, seed=0, swap_some=True):
    """``n`` copies of a tube in random rigid poses, vertex order permuted, with
    their known parametrizations rotated by a random angle (and the ends
    swapped on every other copy): the same shape, differently parametrized.

    Returns ``(meshes, poses)``: ``meshes`` a list of ``(V, F)``; ``poses``
    ``(n, 4, 4)`` analytic frame -> posed. The known ``u`` are registered for
    the stand-in ``parametrize``.
    """
    rng = np.random.default_rng(seed)
    meshes, poses = [], []
    for i in range(n):
        perm = rng.permutation(len(V0))
        inv = np.argsort(perm)
        R = random_rotation(rng)
        t = rng.normal(size=3) * 3.0
        V = V0[perm] @ R.T + t
        F = inv[F0]
        u = u0[perm].copy()
        u[:, 0] = np.mod(u[:, 0] + rng.uniform(0, TWO_PI), TWO_PI)
        if swap_some and i % 2 == 1:
            u = np.column_stack([np.mod(-u[:, 0], TWO_PI), TWO_PI - u[:, 1]])
        KNOWN_U[_key(V)] = u
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        meshes.append((V, F))
        poses.append(T)
    return meshes, np.stack(poses)


def varied_population(n, *, seed=0):
    """``n`` tubes whose bulge moves along them (a 1-mode population, like the
    disks phantom), in random poses; returns a list of ``(V, F)``."""
    rng = np.random.default_rng(seed)
    meshes = []
    for i in range(n):
        V0, F0, u0 = bumpy_tube(bump_at=0.25 + 0.5 * i / max(n - 1, 1))
        m, _ = posed_copies(V0, F0, u0, 1, seed=int(rng.integers(1 << 30)), swap_some=False)
        meshes += m
    return meshes


# ------------------------------------------------------------------ stand-ins
def _standin_load_mesh(source, *, repair=False, largest_component=False, puncture=False,
                       **_):
    if isinstance(source, (tuple, list)):
        V, F = source
    else:
        V, F = _standin_read_mesh(source)
    return np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)


def _standin_read_mesh(path):
    import trimesh

    from igl_tubecorr.errors import MeshFileError

    try:
        m = trimesh.load(str(path), process=False, force="mesh")
    except Exception as e:  # noqa: BLE001 - a stand-in, turned into our error
        raise MeshFileError(f"{path}: cannot read the file ({e})") from e
    if not hasattr(m, "faces") or len(m.faces) == 0:
        raise MeshFileError(f"{path}: no faces found")
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _standin_write_mesh(path, V, F, *, uv=None, vertex_scalars=None):
    import trimesh

    from igl_tubecorr._io import atomic_path

    with atomic_path(path) as tmp:
        trimesh.Trimesh(V, F, process=False).export(str(tmp))


def _standin_parametrize(V, F, *, method="harmonic", height=TWO_PI, **_):
    from types import SimpleNamespace

    u = KNOWN_U[_key(V)].copy()
    u[:, 1] *= height / TWO_PI
    return SimpleNamespace(u=u, F=np.asarray(F, dtype=np.int64), height=height, method=method)


def _standin_nonrigid(shapes, states, *, levels=3, lambda_c, alpha_rho=0.2, progress=False,
                      callback=None, **_):
    from igl_tubecorr.bspline import CylinderGrid, Reparametrization

    states = [s.copy() for s in states]
    for level in range(1, levels + 1):
        for s in states:
            g = CylinderGrid.for_level(level, shapes[0].height)
            rng = np.random.default_rng(level)
            rho = Reparametrization(g)
            # a small, smooth, one-to-one deformation so rho is not the identity
            s.rho = rho.with_theta(0.02 * rng.standard_normal(rho.n_theta) * rho.theta_scale())
        if callback is not None:
            callback(level, [s.copy() for s in states], {"iterations": 0, "mu": 0.0})
    return states, {"levels": levels}


def install_standins(monkeypatch):
    """Install the stand-ins for the functions the library does not have yet;
    return the names installed."""
    installed = []
    mesh = importlib.import_module("igl_tubecorr.mesh")
    for name, fn in (("load_mesh", _standin_load_mesh), ("read_mesh", _standin_read_mesh),
                     ("write_mesh", _standin_write_mesh)):
        if not hasattr(mesh, name):
            monkeypatch.setattr(mesh, name, fn, raising=False)
            installed.append(name)
    try:
        importlib.import_module("igl_tubecorr.parametrization.harmonic")
    except ImportError:
        par = importlib.import_module("igl_tubecorr.parametrization")
        monkeypatch.setattr(par, "parametrize", _standin_parametrize)
        installed.append("parametrize")
    try:
        importlib.import_module("igl_tubecorr.correspondence.nonrigid")
    except ImportError:
        opt = importlib.import_module("igl_tubecorr.correspondence.optimize")
        monkeypatch.setattr(opt, "nonrigid_correspondence", _standin_nonrigid)
        installed.append("nonrigid_correspondence")
    return installed


#: fast optimizer options for tests (few landmarks and samples)
FAST = dict(n_landmarks=400, n_samples=2000, n_init=300, n_p0=100, maxiter=15)
