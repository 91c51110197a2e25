"""Minimal OpenEXR I/O (OpenEXR >= 3 python module, imported lazily).

Arrays are float32 (H, W, 3 or 4), row 0 at the top of the image (EXR scanline order), which
is what sh.project_equirect expects.
"""

import numpy as np


def _openexr():
    try:
        import OpenEXR  # noqa: PLC0415 (lazy on purpose: `import sh` must work without it)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "reading/writing EXR files needs the OpenEXR python module (>= 3.x): "
            "pip install OpenEXR") from exc
    return OpenEXR


def _find(channels, name):
    if name in channels:
        return channels[name]
    hits = [k for k in channels if k.split(".")[-1] == name]
    return channels[hits[0]] if len(hits) == 1 else None


def read_exr(path):
    """Read an EXR file's first part as float32 (H, W, 3) or (H, W, 4) (if it has alpha).

    Accepts interleaved 'RGBA' / 'RGB' channel groups, separate 'R', 'G', 'B' (optional 'A')
    channels (also with a layer prefix such as 'View Layer.Combined.R'), or a single 'Y'
    luminance channel (replicated to RGB).  Row 0 is the top of the image.
    """
    OpenEXR = _openexr()
    with OpenEXR.File(str(path)) as f:
        ch = f.parts[0].channels
        for group in ("RGBA", "RGB"):
            if group in ch:
                return np.ascontiguousarray(ch[group].pixels, dtype=np.float32)
        rgb = [_find(ch, k) for k in "RGB"]
        if all(c is not None for c in rgb):
            a = _find(ch, "A")
            planes = [c.pixels for c in rgb] + ([a.pixels] if a is not None else [])
            return np.ascontiguousarray(np.stack(planes, axis=-1), dtype=np.float32)
        y = _find(ch, "Y")
        if y is not None:
            p = np.asarray(y.pixels, dtype=np.float32)
            return np.ascontiguousarray(np.stack([p, p, p], axis=-1))
        raise ValueError(f"{path}: no RGB(A) or Y channels found (channels: {sorted(ch)})")


def write_exr(path, pixels):
    """Write float32 (H, W, 3) or (H, W, 4) pixels (row 0 = top) as a ZIP-compressed EXR."""
    OpenEXR = _openexr()
    px = np.ascontiguousarray(pixels, dtype=np.float32)
    if px.ndim != 3 or px.shape[2] not in (3, 4):
        raise ValueError(f"pixels must be (H, W, 3) or (H, W, 4), got shape {px.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    name = "RGB" if px.shape[2] == 3 else "RGBA"
    with OpenEXR.File(header, {name: px}) as f:
        f.write(str(path))


__all__ = ["read_exr", "write_exr"]
