"""Independent numpy reference of LPIPS v0.1 AlexNet (normalize=True), for the Rust test
`eval::lpips::tests::peer_real_weights_match_numpy_reference`.

Usage: lpips_ref.py WEIGHTS.safetensors PAIR.safetensors
PAIR holds two f32 tensors "a" and "b" of shape (H, W, 3), RGB in [0, 1].
Prints the LPIPS distance. Computation is NCHW in float64 with im2col through
numpy's sliding_window_view (a different layout and loop structure from the Rust code).
"""
import sys

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from safetensors.numpy import load_file

SHIFT = np.array([-0.030, -0.088, -0.188]).reshape(3, 1, 1)
SCALE = np.array([0.458, 0.448, 0.450]).reshape(3, 1, 1)
# (stride, padding) of torchvision AlexNet's five convolutions
CONV = [(4, 2), (1, 2), (1, 1), (1, 1), (1, 1)]


def conv2d(x, w_hwio, b, stride, pad):
    """x: (C, H, W); w: (kh, kw, cin, cout) cross-correlation, zero padding."""
    w = np.transpose(w_hwio, (3, 2, 0, 1)).astype(np.float64)  # OIHW
    x = np.pad(x, ((0, 0), (pad, pad), (pad, pad)))
    kh, kw = w.shape[2], w.shape[3]
    win = sliding_window_view(x, (kh, kw), axis=(1, 2))[:, ::stride, ::stride]
    # win: (cin, oh, ow, kh, kw)
    return np.einsum("chwij,ocij->ohw", win, w, optimize=True) + b.reshape(-1, 1, 1)


def maxpool(x):
    win = sliding_window_view(x, (3, 3), axis=(1, 2))[:, ::2, ::2]
    return win.max(axis=(3, 4))


def taps(weights, img_hwc):
    x = np.transpose(img_hwc.astype(np.float64), (2, 0, 1))
    x = (2.0 * x - 1.0 - SHIFT) / SCALE
    out = []
    for i, (s, p) in enumerate(CONV):
        x = np.maximum(
            conv2d(x, weights[f"features.{i}.weight"], weights[f"features.{i}.bias"], s, p),
            0.0,
        )
        out.append(x)
        if i < 2:
            x = maxpool(x)
    return out


def lpips(weights, a, b):
    total = 0.0
    for i, (fa, fb) in enumerate(zip(taps(weights, a), taps(weights, b))):
        na = fa / (np.sqrt((fa**2).sum(axis=0, keepdims=True)) + 1e-10)
        nb = fb / (np.sqrt((fb**2).sum(axis=0, keepdims=True)) + 1e-10)
        lin = weights[f"lin.{i}.weight"].astype(np.float64).reshape(-1, 1, 1)
        total += float((lin * (na - nb) ** 2).sum(axis=0).mean())
    return total


def main():
    weights = load_file(sys.argv[1])
    pair = load_file(sys.argv[2])
    print(repr(lpips(weights, pair["a"], pair["b"])))


if __name__ == "__main__":
    main()
