"""Prefiltered environment maps: an equirect radiance map convolved with the GGX lobe (the split sum's first term).

For sharp lobes, where SH truncation loses the reflection's detail, a real-time renderer looks the prefiltered map
up at the reflection direction (Karis 2013). The lobe is the one ``sh.ggx.lobe_band_factors`` projects: the GGX
f cos for a view along the normal, zonal about R, normalized:

    P(R) = int L(l) w(R . l) dl / int w dl,   w(c) = D(sqrt((1 + c) / 2)) G2(c),   c = R . l > 0.

A zonal kernel on an equirect grid is a circular convolution along each row: output row i gets
sum_k IFFT(FFT(L_k dOmega_k) FFT(w(c_ik(dphi)))), exact for the pixel values (no sampling noise), O(H_out H_in W log W).
Arrays are (H, W, 3) with row 0 at the top (+Z) in Blender's equirect mapping (``sh.projection``).
"""

import numpy as np

from .ggx import check_roughness, ggx_d, smith_lambda
from .projection import equirect_directions

MIN_WIDTH = 32
MAX_WIDTH = 512


def lobe_kernel(c, roughness):
    """The unnormalized zonal lobe w(c) of a roughness at cosines c = R . l (zero below the horizon)."""
    alpha = check_roughness(roughness) ** 2
    c = np.asarray(c, dtype=np.float64)
    ch = np.sqrt(np.clip(0.5 * (1.0 + c), 0.0, 1.0))
    w = ggx_d(ch, alpha) / (1.0 + smith_lambda(np.maximum(c, 1e-6), alpha))
    return np.where(c > 0.0, w, 0.0)


def output_width(roughness):
    """Equirect width that resolves the lobe (about two pixels across its width 2 alpha), a power of two."""
    alpha = check_roughness(roughness) ** 2
    w = 2 ** int(np.ceil(np.log2(2.0 * np.pi / alpha)))
    return int(np.clip(w, MIN_WIDTH, MAX_WIDTH))


def box_down(img, width):
    """2x2 box averages (flux preserving) until the map is at most ``width`` wide (or its rows are odd)."""
    img = np.asarray(img, dtype=np.float64)
    while img.shape[1] > width and img.shape[0] % 2 == 0 and img.shape[1] % 2 == 0:
        img = 0.25 * (img[0::2, 0::2] + img[1::2, 0::2] + img[0::2, 1::2] + img[1::2, 1::2])
    return img


def _box_axis(a, n_out):
    """Box-resample axis 0 of ``a`` to ``n_out`` cells: the cumulative sum, linear between cell edges (exact for
    piecewise-constant pixels), differenced at the output edges. O(size)."""
    n_in = a.shape[0]
    c = np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])
    x = np.arange(n_out + 1) * (n_in / n_out)
    i0 = np.minimum(np.floor(x).astype(int), n_in - 1)
    f = (x - i0).reshape((-1,) + (1,) * (a.ndim - 1))
    at = c[i0] + f * (c[i0 + 1] - c[i0])
    return np.diff(at, axis=0) * (n_out / n_in)


def resample(img, H, W):
    """Box-resample a map (h, w, C) to (H, W, C) (any sizes; each output pixel the mean of what it covers)."""
    img = np.asarray(img, dtype=np.float64)
    return _box_axis(_box_axis(img, H).swapaxes(0, 1), W).swapaxes(0, 1)


def _solid_angles(H, W):
    theta = np.arange(H + 1) * np.pi / H
    return (np.cos(theta[:-1]) - np.cos(theta[1:])) * (2.0 * np.pi / W)


def prefilter(img, roughness, width=None):
    """The prefiltered map (width // 2, width, 3) of an equirect radiance map (H, W, 3) at a roughness.

    ``width`` defaults to :func:`output_width` (at most the map's width); the input is box-averaged to twice that
    (when it is larger) and the convolution is computed at its columns, then pairs of columns are averaged (the
    output pixel centres lie halfway).
    """
    r = check_roughness(roughness)
    width = output_width(r) if width is None else int(width)
    if np.ndim(img) != 3:
        raise ValueError(f"the map must be (H, W, C), got shape {np.shape(img)}")
    src = box_down(img, 2 * width)
    H, W = src.shape[:2]
    width = min(width, W)
    if W % width or W > 2 * width:            # odd sizes: box-resample to twice the output width
        src = resample(src, width, 2 * width)
        H, W = src.shape[:2]
    f = W // width
    th_in = (np.arange(H) + 0.5) * np.pi / H
    th_out = (np.arange(width // 2) + 0.5) * np.pi / (width // 2)
    dphi = 2.0 * np.pi * np.arange(W) / W
    spec = np.fft.rfft(src * _solid_angles(H, W)[:, None, None], axis=1)      # (H, W/2+1, 3)
    area = _solid_angles(H, W)
    out = np.empty((len(th_out), W, src.shape[2]))
    for i, t in enumerate(th_out):
        c = np.sin(t) * np.sin(th_in)[:, None] * np.cos(dphi)[None, :] + np.cos(t) * np.cos(th_in)[:, None]
        w = lobe_kernel(c, r)                                                   # (H, W) over row k, offset
        norm = float((w.sum(axis=1) * area).sum())
        k = np.fft.rfft(w, axis=1)
        out[i] = np.fft.irfft(np.einsum("kf,kfc->fc", k, spec), n=W, axis=0) / norm
    return out.reshape(len(th_out), width, f, -1).mean(axis=2)


def prefilter_direct(img, roughness, dirs):
    """P at unit directions (N, 3) by a direct sum over the map's pixels (a slow reference for tests)."""
    r = check_roughness(roughness)
    H, W = img.shape[:2]
    d = equirect_directions(H, W).reshape(-1, 3)
    a = np.repeat(_solid_angles(H, W), W)
    w = lobe_kernel(np.asarray(dirs, dtype=np.float64) @ d.T, r) * a
    return (w @ img.reshape(-1, img.shape[2])) / w.sum(axis=1)[:, None]


def lookup(env, dirs):
    """Bilinear lookup of an equirect map (H, W, C) at unit directions (N, 3), as Blender's Linear interpolation
    (columns wrap, rows clamp)."""
    H, W = env.shape[:2]
    d = np.asarray(dirs, dtype=np.float64)
    u = 0.5 - np.arctan2(d[:, 1], d[:, 0]) / (2.0 * np.pi)
    v = 0.5 + np.arcsin(np.clip(d[:, 2], -1.0, 1.0)) / np.pi
    x = u * W - 0.5
    y = (1.0 - v) * H - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    ya, yb = np.clip(y0, 0, H - 1), np.clip(y0 + 1, 0, H - 1)
    xa, xb = x0 % W, (x0 + 1) % W
    top = env[ya, xa] * (1 - fx) + env[ya, xb] * fx
    bot = env[yb, xa] * (1 - fx) + env[yb, xb] * fx
    return top * (1 - fy) + bot * fy
