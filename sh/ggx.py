"""GGX specular lobes for SH relighting: zonal band factors, the split-sum environment BRDF, and node programs.

Conventions (the Principled BSDF as Cycles renders it, ``intern/cycles/kernel/closure/bsdf_microfacet.h``):

* roughness r is Blender's Roughness input; alpha = r**2; mu = n . v (v towards the viewer);
* GGX distribution D(h) = alpha^2 / (pi (1 + (alpha^2 - 1) cos^2 theta_h)^2), height-correlated Smith masking
  G2 = 1 / (1 + Lambda(mu_v) + Lambda(mu_l)), Lambda(mu) = (sqrt(1 + alpha^2 tan^2) - 1) / 2;
  single-scatter BRDF f = F(v . h) D G2 / (4 mu_v mu_l);
* Fresnel F = f0 + (1 - f0) s(v . h) with a *shape* s: ``"schlick"`` (1 - c)^5 (metals: Cycles' F82-tint with its
  default white tint is exactly Schlick with f0 = Base Color), or a float eta: the exact dielectric Fresnel remapped
  to s = (F_eta(c) - F_eta(1)) / (1 - F_eta(1)) (Cycles' generalized Schlick with a negative exponent);
* multiple scattering as Cycles' energy preservation: the single-scatter lobe times 1 + Fms (1 - E) / E, with
  E(mu) the albedo for F = 1, E_avg = 2 int E mu dmu, Fss = 2 int F mu dmu, Fms = Fss E_avg / (1 - Fss (1 - E_avg));
* SH lobe: the normalized lobe f cos for a view along the normal is zonal about n = the reflection vector; its
  band factors g_l (g_0 = 1) make the prefiltered radiance P(R) = sum_l g_l sum_m L_lm y_lm(R);
* split sum: specular radiance ~= P(R) * albedo(mu), albedo(mu) = (f0 A(mu) + B(mu)) (1 + Fms M(mu)),
  M = (1 - E) / E. Grazing views stretch the real lobe in the plane of n and v: :class:`MultiLobe` sums zonal
  lobes spread in that plane, fitted to the lobe's SH projection under a natural lighting spectrum.

Integrals use Gauss-Legendre quadrature in the GGX sampling variable xi (tan^2 theta_h = alpha^2 xi / (1 - xi)), so
the peaked distribution becomes a smooth integrand.
"""

import functools

import numpy as np

from .basis import _recurrence_constants
from .truncation import band_power

MIN_ROUGHNESS = 0.02          # below this the lobe is a mirror; callers clamp to their own supported minimum
_NXI = 192
_NPHI = 96


def check_roughness(roughness):
    r = float(roughness)
    if not np.isfinite(r) or not MIN_ROUGHNESS <= r <= 1.0:
        raise ValueError(f"roughness must be in [{MIN_ROUGHNESS}, 1], got {roughness!r}")
    return r


def ggx_d(cos_h, alpha):
    a2 = alpha * alpha
    c2 = np.asarray(cos_h, dtype=np.float64) ** 2
    return a2 / (np.pi * (1.0 + (a2 - 1.0) * c2) ** 2)


def smith_lambda(mu, alpha):
    mu = np.clip(np.asarray(mu, dtype=np.float64), 1e-12, 1.0)
    tan2 = np.maximum(1.0 / (mu * mu) - 1.0, 0.0)
    return 0.5 * (np.sqrt(1.0 + alpha * alpha * tan2) - 1.0)


def fresnel_dielectric(c, eta):
    """Exact unpolarized Fresnel reflectance of a dielectric interface (cosine c of the incident angle)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    g2 = eta * eta - 1.0 + c * c
    g = np.sqrt(np.maximum(g2, 0.0))
    a = (g - c) / (g + c)
    b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
    return np.where(g2 > 0.0, 0.5 * a * a * (1.0 + b * b), 1.0)


def f0_from_ior(eta):
    return ((eta - 1.0) / (eta + 1.0)) ** 2


def ior_from_f0(f0):
    s = np.sqrt(np.clip(f0, 0.0, 0.999999))
    return (1.0 + s) / (1.0 - s)


def fresnel_shape(c, shape):
    """s(c) of F = f0 + (1 - f0) s: ``"schlick"`` or a dielectric eta (see the module docstring)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    if isinstance(shape, str):
        if shape != "schlick":
            raise ValueError(f"unknown Fresnel shape {shape!r}")
        return (1.0 - c) ** 5
    f0 = f0_from_ior(shape)
    return (fresnel_dielectric(c, shape) - f0) / (1.0 - f0)


def brdf_cos(v, l, n, roughness, f0=1.0, shape="schlick"):
    """Single-scatter GGX f(v, l) * max(n.l, 0) for unit vectors (..., 3): for brute-force checks and suns."""
    alpha = roughness * roughness
    mu_v = np.sum(v * n, axis=-1)
    mu_l = np.sum(l * n, axis=-1)
    h = v + l
    h = h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-300)
    ch = np.sum(h * n, axis=-1)
    vh = np.sum(v * h, axis=-1)
    F = f0 + (1.0 - f0) * fresnel_shape(vh, shape)
    G = 1.0 / (1.0 + smith_lambda(mu_v, alpha) + smith_lambda(mu_l, alpha))
    val = F * ggx_d(ch, alpha) * G / (4.0 * np.maximum(mu_v, 1e-12))
    return np.where((mu_v > 0) & (mu_l > 0), val, 0.0)


@functools.lru_cache(maxsize=8)
def _gauss(n):
    x, w = np.polynomial.legendre.leggauss(n)
    return x, w


def _xi_nodes(alpha, xi_max, n):
    x, w = _gauss(n)
    xi = 0.5 * xi_max * (x + 1.0)
    cos2 = (1.0 - xi) / (1.0 - xi + alpha * alpha * xi)
    return xi, 0.5 * xi_max * w, np.sqrt(cos2)


def lobe_band_factors(roughness, order):
    """g_l, l < order, of the normalized zonal lobe f cos (view along the normal, F = 1): g_0 = 1."""
    r = check_roughness(roughness)
    alpha = r * r
    # v = n: l = reflect(n, h) has cos theta_l = cos 2 theta_h, upper hemisphere while theta_h < 45 deg.
    # int g(h) D cos theta_h dw_h = int_0^1 g dxi, and f cos dw_l = D G2 / 4 * 4 cos theta_h dw_h.
    _, w, ch = _xi_nodes(alpha, 1.0 / (1.0 + alpha * alpha), 256)
    cl = 2.0 * ch * ch - 1.0
    weight = w / (1.0 + smith_lambda(cl, alpha))         # Lambda(mu_v = 1) = 0
    p = np.polynomial.legendre.legvander(cl, order - 1)  # P_l(cos theta_l)
    m = weight @ p
    return m / m[0]


def lobe_coefficients(roughness, order):
    """SH coefficients (order**2,) of the normalized lobe about +Z (zonal: only m = 0 nonzero)."""
    g = lobe_band_factors(roughness, order)
    c = np.zeros(order * order)
    for l in range(order):
        c[l * (l + 1)] = g[l] * np.sqrt((2 * l + 1) / (4.0 * np.pi))
    return c


def _albedo_terms(roughness, mu, shape):
    """Single-scatter integrals over l for view cosines mu: (E with F = 1, E_s with F = s)."""
    alpha = roughness * roughness
    mu = np.clip(np.atleast_1d(np.asarray(mu, dtype=np.float64)), 1e-4, 1.0)
    _, wxi, ch = _xi_nodes(alpha, 1.0, _NXI)
    phi = (np.arange(_NPHI) + 0.5) * (2.0 * np.pi / _NPHI)
    sh_ = np.sqrt(np.maximum(1.0 - ch * ch, 0.0))
    hx = sh_[:, None] * np.cos(phi)[None, :]
    hz = np.broadcast_to(ch[:, None], hx.shape)
    out_e, out_s = [], []
    for m in mu:
        sv = np.sqrt(1.0 - m * m)
        vh = sv * hx + m * hz                      # v = (sin, 0, cos)
        mu_l = 2.0 * vh * hz - m
        ok = (vh > 0) & (mu_l > 0)
        g2 = 1.0 / (1.0 + smith_lambda(m, alpha) + smith_lambda(np.where(ok, mu_l, 1.0), alpha))
        # f cos dw_l = F D G2 (v.h) / mu_v dw_h, and D cos theta_h dw_h = dxi dphi / (2 pi)
        val = np.where(ok, g2 * vh / (m * hz), 0.0) * wxi[:, None] / _NPHI
        out_e.append(val.sum())
        out_s.append((val * fresnel_shape(vh, shape)).sum())
    return np.array(out_e), np.array(out_s)


def directional_albedo(roughness, mu, f0=1.0, shape="schlick", multiscatter=True):
    """int f cos dw_l for view cosines mu (scalar f0 or an array broadcast against mu's axis 0 last)."""
    fit = env_brdf(roughness, shape)
    return fit.albedo(mu, f0, multiscatter)


class EnvBRDF:
    """The split-sum environment BRDF of one roughness and Fresnel shape: A, B, M tabulated on mu."""

    def __init__(self, roughness, shape):
        self.roughness = check_roughness(roughness)
        self.shape = shape
        self.mu = np.linspace(0.0, 1.0, 65) ** 1.5 * (1.0 - 1e-3) + 1e-3
        e, es = _albedo_terms(self.roughness, self.mu, shape)
        self.E = e
        self.A = e - es
        self.B = es
        self.M = (1.0 - e) / e
        x, w = _gauss(64)
        mm = 0.5 * (x + 1.0)
        e_m, _ = _albedo_terms(self.roughness, mm, shape)
        self.E_avg = float(np.sum(w * e_m * mm))      # 2 int E mu dmu with dmu = w / 2
        self.s_avg = float(np.sum(w * fresnel_shape(mm, shape) * mm))

    def fss(self, f0):
        return np.asarray(f0, dtype=np.float64) + (1.0 - np.asarray(f0, dtype=np.float64)) * self.s_avg

    def fms(self, f0):
        fss = self.fss(f0)
        return fss * self.E_avg / (1.0 - fss * (1.0 - self.E_avg))

    def _at(self, table, mu):
        return np.interp(np.clip(mu, self.mu[0], 1.0), self.mu, table)

    def albedo(self, mu, f0=1.0, multiscatter=True):
        mu = np.asarray(mu, dtype=np.float64)
        f0 = np.asarray(f0, dtype=np.float64)
        a, b = self._at(self.A, mu), self._at(self.B, mu)
        if f0.ndim:
            a, b, mu_m = a[..., None], b[..., None], mu[..., None]
        else:
            mu_m = mu
        single = f0 * a + b
        if not multiscatter:
            return single
        return single * (1.0 + self.fms(f0) * self._at(self.M, mu_m))

    def polynomials(self, degree=6, mu_min=0.05):
        """Least-squares power-series coefficients (lowest first) of A, B, M over mu in [mu_min, 1] (for nodes)."""
        ok = self.mu >= mu_min
        x = self.mu[ok]
        return {k: np.polynomial.polynomial.polyfit(x, getattr(self, k)[ok], degree) for k in ("A", "B", "M")}


@functools.lru_cache(maxsize=64)
def _env_brdf_cached(roughness, shape):
    return EnvBRDF(roughness, shape)


def env_brdf(roughness, shape="schlick"):
    """The (cached) :class:`EnvBRDF` for a roughness and a Fresnel shape ("schlick" or a dielectric eta)."""
    shape = shape if isinstance(shape, str) else round(float(shape), 6)
    return _env_brdf_cached(round(check_roughness(roughness), 6), shape)


def principled_f0(ior, specular_ior_level=0.5):
    """(f0, eta) of the Principled BSDF's dielectric layer as Cycles computes them."""
    eta = float(ior)
    f0 = f0_from_ior(eta)
    if specular_ior_level != 0.5:
        f0 = min(f0 * 2.0 * float(specular_ior_level), 1.0)
        eta = float(ior_from_f0(f0))
        if ior < 1.0:
            eta = 1.0 / eta
    return f0, eta


# ---------------------------------------------------------------------------------------------------------------
# What order holds what roughness

def truncation_error(coeffs, roughness, orders, channels="luminance"):
    """Relative RMS over all reflection directions of the order-n prefiltered radiance against the full one.

    Parseval: err(n) = sqrt(sum_{l >= n} g_l^2 P_l) / sqrt(sum_l g_l^2 P_l), P_l the band power of ``coeffs``
    (whose own order is the reference)."""
    p = band_power(coeffs, channels)
    g = lobe_band_factors(roughness, len(p))
    e = g * g * p
    total = e.sum()
    if total <= 0:
        return np.zeros(len(np.atleast_1d(orders)))
    tail = np.concatenate([np.cumsum(e[::-1])[::-1], [0.0]])
    return np.sqrt(tail[np.minimum(np.atleast_1d(orders), len(p))] / total)


def min_roughness(coeffs, order, budget, channels="luminance", grid=None):
    """The lowest roughness whose order-``order`` prefiltered radiance meets ``budget`` (relative, e.g. 0.02)."""
    grid = np.round(np.arange(0.05, 1.0001, 0.01), 2) if grid is None else grid
    for r in grid:
        if truncation_error(coeffs, r, [order], channels)[0] <= budget:
            return float(r)
    return 1.0


def sun_highlight(v, n, sun_dir, roughness, f0=1.0, shape="schlick"):
    """GGX f(v, s) max(n.s, 0) with multiscatter energy preservation: a sun of flux Phi adds Phi * this."""
    mu = np.sum(v * n, axis=-1)
    fit = env_brdf(roughness, shape)
    ms = 1.0 + fit.fms(f0) * fit._at(fit.M, mu)
    return brdf_cos(v, np.broadcast_to(sun_dir, np.shape(v)), n, roughness, f0, shape) * ms


# ---------------------------------------------------------------------------------------------------------------
# The SH basis as a straight-line program (for node trees; evaluated here to test it)

def basis_program(order):
    """Operations computing y_i(x, y, z), i < order**2, with the trig-free recurrence of :mod:`sh.basis`.

    Returns (ops, outputs): ops is a list of tuples, each defining value number k = its index:
    ("in", name) with name in x, y, z; ("mul", a, b) = v_a v_b; ("scale", a, c) = c v_a; ("sub", a, b);
    ("add", a, b); ("madd", a, c, b) = c v_a + v_b; ("const", c). outputs[i] is the value number of y_i."""
    qmm, sub, ab = _recurrence_constants(order)
    ops = [("in", "x"), ("in", "y"), ("in", "z")]

    def op(*t):
        ops.append(t)
        return len(ops) - 1

    X, Y, Z = 0, 1, 2
    cs = [(None, None)]
    if order > 1:
        cs.append((X, Y))
    for m in range(2, order):
        c, s = cs[-1]
        cn = op("sub", op("mul", X, c), op("mul", Y, s))
        sn = op("add", op("mul", X, s), op("mul", Y, c))
        cs.append((cn, sn))
    out = [None] * (order * order)
    q1 = q2 = None
    for l in range(order):
        q = [None] * (l + 1)
        if l >= 2:
            a, abv = ab[l]
            for m in range(l - 1):
                q[m] = op("madd", op("mul", Z, q1[m]), float(a[m, 0]), op("scale", q2[m], -float(abv[m, 0])))
        if l >= 1:
            q[l - 1] = op("scale", Z, float(sub[l] * qmm[l - 1]))
        q[l] = op("const", float(qmm[l]))
        base = l * (l + 1)
        out[base] = q[0]
        for m in range(1, l + 1):
            c, s = cs[m]
            k = np.sqrt(2.0)
            if ops[q[m]][0] == "const":
                out[base + m] = op("scale", c, k * ops[q[m]][1])
                out[base - m] = op("scale", s, k * ops[q[m]][1])
            else:
                qk = op("scale", q[m], k)
                out[base + m] = op("mul", qk, c)
                out[base - m] = op("mul", qk, s)
        q2, q1 = q1, q
    return ops, out


def run_program(ops, outputs, dirs):
    """Evaluate a :func:`basis_program` on directions (N, 3): (N, len(outputs))."""
    d = np.asarray(dirs, dtype=np.float64)
    vals = []
    src = {"x": d[:, 0], "y": d[:, 1], "z": d[:, 2]}
    for t in ops:
        kind = t[0]
        if kind == "in":
            vals.append(src[t[1]])
        elif kind == "const":
            vals.append(np.full(len(d), t[1]))
        elif kind == "mul":
            vals.append(vals[t[1]] * vals[t[2]])
        elif kind == "scale":
            vals.append(vals[t[1]] * t[2])
        elif kind == "sub":
            vals.append(vals[t[1]] - vals[t[2]])
        elif kind == "add":
            vals.append(vals[t[1]] + vals[t[2]])
        elif kind == "madd":
            vals.append(vals[t[1]] * t[2] + vals[t[3]])
        else:
            raise ValueError(f"unknown op {kind!r}")
    return np.stack([vals[k] for k in outputs], axis=1)


# ---------------------------------------------------------------------------------------------------------------
# The lobe seen from an oblique view: a zonal fit about its mean direction

def _view_lobe_one(alpha, mu, order):
    """(t, g, k) for one view cosine: the lobe's mean direction d = normalize(n + t (R - n)), its band factors and
    its tangential spread k = E[(w . t)^2 - (w . b)^2] (t the unit tangent toward R, b = n x t): a tangent-plane
    quadratic form w^T Q w (Q n = 0, trace 0) averages to k t^T Q t over the lobe."""
    l, w = _view_samples(alpha, mu)
    k = float(w @ (l[:, 0] ** 2 - l[:, 1] ** 2))
    c = w @ l
    d = c / np.linalg.norm(c)                            # the lobe's mean direction, in the plane of n and R
    g = w @ np.polynomial.legendre.legvander(np.clip(l @ d, -1.0, 1.0), order - 1)
    g = g / g[0]
    theta_d = np.arctan2(-d[0], d[2])                    # v = (sin, 0, cos) reflects to R = (-sin, 0, cos)
    tan_d = np.tan(theta_d)
    theta_r = np.arccos(np.clip(mu, -1.0, 1.0))
    t = tan_d / (np.sin(theta_r) + tan_d * (1.0 - np.cos(theta_r)))
    return float(t), g, k


class ViewLobe:
    """Band factors g_l(mu), the mean-direction blend t(mu) and the tangential spread k(mu) of one roughness,
    tabulated on mu."""

    def __init__(self, roughness, order):
        self.roughness = check_roughness(roughness)
        self.order = order
        self.mu = np.linspace(0.0, 1.0, 41) ** 1.5 * (0.999 - 0.02) + 0.02   # t -> its limit, not 1, as mu -> 1
        alpha = self.roughness ** 2
        res = [_view_lobe_one(alpha, m, order) for m in self.mu]
        self.t = np.array([r[0] for r in res])
        self.g = np.array([r[1] for r in res])
        self.k = np.array([r[2] for r in res])

    def at(self, mu):
        """(t, g (order,)) interpolated at a view cosine."""
        m = float(np.clip(mu, self.mu[0], 1.0))
        return float(np.interp(m, self.mu, self.t)), np.array([np.interp(m, self.mu, self.g[:, l])
                                                                for l in range(self.order)])

    def polynomials(self, degree=6, mu_min=0.05):
        """Power-series coefficients (lowest first) over mu in [mu_min, 1]: {"t": ..., "q": ..., "g<l>": ...} for
        l >= 1; q = k / (1 - mu^2), so that the lobe averages a tangent-plane quadratic form w^T Q w to
        q R^T Q R (R the mirror direction: R^T Q R = (1 - mu^2) t^T Q t)."""
        ok = self.mu >= mu_min
        x = self.mu[ok]
        out = {"t": np.polynomial.polynomial.polyfit(x, self.t[ok], degree),
               "q": np.polynomial.polynomial.polyfit(x, self.k[ok] / (1.0 - x * x), degree)}
        for l in range(1, self.order):
            out[f"g{l}"] = np.polynomial.polynomial.polyfit(x, self.g[ok, l], degree)
        return out


@functools.lru_cache(maxsize=32)
def _view_lobe_cached(roughness, order):
    return ViewLobe(roughness, order)


def view_lobe(roughness, order):
    """The (cached) :class:`ViewLobe` of a roughness up to ``order`` bands."""
    return _view_lobe_cached(round(check_roughness(roughness), 6), int(order))


def lobe_direction(n, R, t):
    d = n + t * (R - n)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


# ---------------------------------------------------------------------------------------------------------------
# The oblique lobe as a sum of zonal lobes spread in the plane of n and v

NATURAL_SPECTRUM = 2.0        # natural lighting: band power falls as (l + 1)^-2 (per coefficient / (2l + 1))
_T_RANGE = (-0.3, 1.8)        # lobe directions n + t (R - n) searched over this range of t
_RIDGE = 1e-6


def natural_spectrum(order, exponent=NATURAL_SPECTRUM):
    """Expected power per SH coefficient of band l (l < order) of natural lighting, (l + 1)^-exponent / (2l + 1)."""
    l = np.arange(order)
    return (1.0 + l) ** -exponent / (2 * l + 1)


def _view_samples(alpha, mu):
    """Directions (K, 3) and normalized weights (K,) of the lobe f cos for v = (sin, 0, cos), n = +Z (F = 1)."""
    _, wxi, ch = _xi_nodes(alpha, 1.0, _NXI)
    phi = (np.arange(_NPHI) + 0.5) * (2.0 * np.pi / _NPHI)
    s_h = np.sqrt(np.maximum(1.0 - ch * ch, 0.0))
    h = np.stack([s_h[:, None] * np.cos(phi), s_h[:, None] * np.sin(phi),
                  np.broadcast_to(ch[:, None], (len(ch), _NPHI))], -1)
    v = np.array([np.sqrt(1.0 - mu * mu), 0.0, mu])
    vh = h @ v
    l = 2.0 * vh[..., None] * h - v
    ok = (vh > 0) & (l[..., 2] > 0)
    g2 = 1.0 / (1.0 + smith_lambda(mu, alpha) + smith_lambda(np.where(ok, l[..., 2], 1.0), alpha))
    w = (g2 * vh / (mu * h[..., 2]) * wxi[:, None])[ok]
    return l[ok], w / w.sum()


def view_projection(roughness, mu, order):
    """F_lm (order**2,): the SH projection of the normalized lobe for view cosine mu, n = +Z, v in the XZ plane."""
    return _view_projection_cached(round(check_roughness(roughness), 6), float(mu), int(order)).copy()


@functools.lru_cache(maxsize=512)
def _view_projection_cached(roughness, mu, order):
    from .basis import basis
    l, w = _view_samples(roughness ** 2, mu)
    return w @ basis(l, order)


def lobe_directions(mu, t):
    """normalize(n + t (R - n)) for n = +Z and R = (-sin, 0, mu), t of any shape: (..., 3)."""
    t = np.asarray(t, dtype=np.float64)
    s = np.sqrt(1.0 - mu * mu)
    d = np.stack([-t * s, np.zeros_like(t), 1.0 - t * (1.0 - mu)], -1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def fit_band_factors(F, Y, order):
    """Least-squares g (..., J, order) of J zonal lobes whose basis rows at their directions are Y (..., J, order**2)
    against the lobe projection F (order**2,), band by band (g_0 = 1/J each), and the squared residual per band."""
    J = Y.shape[-2]
    g = np.zeros(Y.shape[:-2] + (J, order))
    res = np.zeros(Y.shape[:-2] + (order,))
    for l in range(order):
        sl = slice(l * l, (l + 1) ** 2)
        A, f = Y[..., sl], F[sl]
        if l == 0:
            g[..., 0] = 1.0 / J
        else:
            M = A @ np.swapaxes(A, -1, -2) + _RIDGE * np.eye(J)
            g[..., l] = np.linalg.solve(M, (A @ f)[..., None])[..., 0]
        r = f - np.einsum('...j,...jm->...m', g[..., l], A)
        res[..., l] = (r * r).sum(-1)
    return g, res


def _t_combos(grid, count):
    import itertools
    return np.array([c for c in itertools.product(grid, repeat=count)
                     if all(c[i] < c[i + 1] for i in range(count - 1))])


def _fit_directions(F, mu, order, count, spectrum):
    """The t_j (count,) minimizing the spectrum-weighted residual against the lobe projection F at one view cosine:
    a coarse grid, then finer."""
    from .basis import basis
    best = None
    import itertools
    for step, combos in ((0.1, None), (0.02, 0), (0.004, 0)):
        if combos is None:
            combos = _t_combos(np.arange(_T_RANGE[0], _T_RANGE[1] + 1e-9, step), count)
        else:
            combos = best[None] + np.array(list(itertools.product(np.arange(-5, 6) * step, repeat=count)))
            combos = combos[np.all(np.diff(combos, axis=1) > 0, axis=1)]
        Y = basis(lobe_directions(mu, combos.ravel()), order).reshape(len(combos), count, -1)
        _, res = fit_band_factors(F, Y, order)
        best = combos[np.argmin(res @ spectrum)]
    return best


class MultiLobe:
    """``count`` zonal lobes about d_j = normalize(n + t_j(mu) (R - n)) with band factors g_l^j(mu), fitted per view
    cosine to the lobe's SH projection weighted by the natural lighting spectrum; their sum replaces the lobe:
    P = sum_j sum_l g_l^j sum_m L_lm y_lm(d_j). t_j and g_l^j are degree-``degree`` polynomials in mu on
    [mu_min, 1] (what the nodes evaluate); ``error(mu)`` is the weighted relative residual of those polynomials."""

    def __init__(self, roughness, order, count, degree=6, mu_min=0.05):
        self.roughness = check_roughness(roughness)
        self.order, self.count, self.degree, self.mu_min = int(order), int(count), int(degree), float(mu_min)
        self.spectrum = natural_spectrum(self.order)
        self.mu = np.linspace(0.0, 1.0, 33) ** 1.5 * (0.999 - mu_min) + mu_min
        P = np.polynomial.polynomial
        t = np.array([_fit_directions(self.projection(m), m, self.order, self.count, self.spectrum) for m in self.mu])
        self.t_poly = [P.polyfit(self.mu, t[:, j], self.degree) for j in range(self.count)]
        g = np.array([self._solve(m)[0] for m in self.mu])            # band factors at the polynomial directions
        self.g_poly = np.array([[P.polyfit(self.mu, g[:, j, l], self.degree) for l in range(self.order)]
                                for j in range(self.count)])

    def projection(self, mu):
        """The lobe's projection F_lm at a view cosine (:func:`view_projection`)."""
        return view_projection(self.roughness, mu, self.order)

    def _solve(self, mu):
        from .basis import basis
        F = self.projection(mu)
        Y = basis(lobe_directions(mu, self.t(mu)), self.order)
        g, res = fit_band_factors(F, Y, self.order)
        bands = np.repeat(np.arange(self.order), 2 * np.arange(self.order) + 1)
        return g, float(res @ self.spectrum), float((F * F) @ self.spectrum[bands])

    def t(self, mu):
        """t_j (count,) at one view cosine."""
        m = max(float(mu), self.mu_min)
        return np.array([np.polynomial.polynomial.polyval(m, c) for c in self.t_poly])

    def g(self, mu):
        """g_l^j (count, order) at one view cosine (from the polynomials)."""
        m = max(float(mu), self.mu_min)
        return np.polynomial.polynomial.polyval(m, self.g_poly.transpose(2, 0, 1))

    def coefficients(self, mu):
        """The model's SH coefficients (order**2,) in the frame of :func:`view_projection`."""
        from .basis import basis
        bands = np.repeat(np.arange(self.order), 2 * np.arange(self.order) + 1)
        Y = basis(lobe_directions(mu, self.t(mu)), self.order)
        return np.einsum('jm,jm->m', self.g(mu)[:, bands], Y)

    def error(self, mu):
        """Spectrum-weighted relative RMS of the model against the lobe's projection at a view cosine."""
        F = self.projection(mu)
        d = F - self.coefficients(mu)
        bands = np.repeat(np.arange(self.order), 2 * np.arange(self.order) + 1)
        return float(np.sqrt((d * d) @ self.spectrum[bands] / ((F * F) @ self.spectrum[bands])))

    def mean_error(self):
        """RMS of :meth:`error` over a sphere's pixels seen head on (view cosines weighted by mu)."""
        x, w = _gauss(12)
        m = 0.5 * (x + 1.0) * (1.0 - self.mu_min) + self.mu_min
        e = np.array([self.error(v) for v in m])
        return float(np.sqrt(np.sum(w * m * e * e) / np.sum(w * m)))


@functools.lru_cache(maxsize=32)
def _multi_lobe_cached(roughness, order, count):
    return MultiLobe(roughness, order, count)


def multi_lobe(roughness, order, count):
    """The (cached) :class:`MultiLobe` of a roughness, SH order and number of lobes."""
    return _multi_lobe_cached(round(check_roughness(roughness), 6), int(order), int(count))


def lobe_count(roughness, order, budget, max_count=2):
    """The fewest zonal lobes (up to ``max_count``) whose :meth:`MultiLobe.mean_error` is within ``budget``."""
    for count in range(1, max_count):
        if multi_lobe(roughness, order, count).mean_error() <= budget:
            return count
    return max_count
