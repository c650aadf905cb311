"""Independent numpy re-implementations of the TF1 rules, for tests only.

Written from the spec (original_tf1.md), not from our TF code: loops and
plain numpy, slow but obvious.
"""
import numpy as np


def sample_np(image, x, y):
    """The tf_warp sampling rule at float positions: int truncation, both corners clipped to
    the image, bilinear weights from the clipped corners.  image [B, H, W, C]; x, y [B, ...]."""
    image = np.asarray(image, np.float64)
    b, h, w, _ = image.shape
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    x0, y0 = np.trunc(x).astype(np.int64), np.trunc(y).astype(np.int64)  # toward zero, as int32()
    x1, y1 = x0 + 1, y0 + 1
    x0, x1 = np.clip(x0, 0, w - 1), np.clip(x1, 0, w - 1)
    y0, y1 = np.clip(y0, 0, h - 1), np.clip(y1, 0, h - 1)
    n = np.arange(b).reshape((b,) + (1,) * (x.ndim - 1))
    wa = ((x1 - x) * (y1 - y))[..., None]
    wb = ((x1 - x) * (y - y0))[..., None]
    wc = ((x - x0) * (y1 - y))[..., None]
    wd = ((x - x0) * (y - y0))[..., None]
    return (wa * image[n, y0, x0] + wb * image[n, y1, x0]
            + wc * image[n, y0, x1] + wd * image[n, y1, x1])


def bilinear_np(image, xy):
    """Plain bilinear interpolation of image [H, W, C] at float points xy [N, 2] (x, y), clamped
    to the image: the ground-truth sampler of the synthetic-world tests.  Unlike the tf_warp
    rule it has no quirk at the last row / column, which those tests must not see."""
    image = np.asarray(image, np.float64)
    h, w = image.shape[:2]
    x, y = np.clip(xy[:, 0], 0, w - 1), np.clip(xy[:, 1], 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(int), w - 2)
    y0 = np.minimum(np.floor(y).astype(int), h - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    return ((image[y0, x0] * (1 - fx) + image[y0, x0 + 1] * fx) * (1 - fy)
            + (image[y0 + 1, x0] * (1 - fx) + image[y0 + 1, x0 + 1] * fx) * fy)


def warp_np(image, flow):
    """tf_warp: image [B, H, W, C] sampled at p + flow(p) for every pixel p (the one numpy
    reference of the TF1 warp in the tests)."""
    flow = np.asarray(flow, np.float64)
    _, h, w, _ = flow.shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    return sample_np(image, x[None] + flow[..., 0], y[None] + flow[..., 1])


def l2n_np(x):
    return x / np.sqrt(np.maximum((x * x).sum(-1, keepdims=True), 1e-12))


def window_pairs(b, h, w, d=4):
    """Every (n, y, x, yy, xx, channel) of a (2d+1)^2 window that lands inside the map;
    channel = (dy+d)*(2d+1)+(dx+d) with (yy, xx) = (y+dy, x+dx)."""
    k = 2 * d + 1
    for n in range(b):
        for y in range(h):
            for x in range(w):
                for dy in range(-d, d + 1):
                    for dx in range(-d, d + 1):
                        yy, xx = y + dy, x + dx
                        if 0 <= yy < h and 0 <= xx < w:
                            yield n, y, x, yy, xx, (dy + d) * k + dx + d


def cost_volume_np(x1, x2, d=4):
    """Brute-force loops: channel (dy+d)*(2d+1)+(dx+d) = sum_c x1[y,x,c] x2[y+dy,x+dx,c]."""
    b, h, w, _ = x1.shape
    out = np.zeros((b, h, w, (2 * d + 1) ** 2))
    for n, y, x, yy, xx, ch in window_pairs(b, h, w, d):
        out[n, y, x, ch] = np.dot(x1[n, y, x], x2[n, yy, xx])
    return out


def cost_volume_adjoint_np(x1, x2, g, d=4):
    """d/dx1 and d/dx2 of sum(cost_volume(x1, x2) * g), by the same brute-force rule."""
    g1, g2 = np.zeros_like(x1, np.float64), np.zeros_like(x2, np.float64)
    for n, y, x, yy, xx, ch in window_pairs(*x1.shape[:3], d):
        g1[n, y, x] += g[n, y, x, ch] * x2[n, yy, xx]
        g2[n, yy, xx] += g[n, y, x, ch] * x1[n, y, x]
    return g1, g2


def cost_volume_np_fast(x1, x2, d=4):
    """Same rule, vectorised over pixels (for network-size inputs)."""
    b, h, w, c = x1.shape
    k = 2 * d + 1
    p = np.zeros((b, h + 2 * d, w + 2 * d, c))
    p[:, d:d + h, d:d + w] = x2
    out = np.empty((b, h, w, k * k))
    for dy in range(-d, d + 1):
        for dx in range(-d, d + 1):
            out[..., (dy + d) * k + dx + d] = (x1 * p[:, d + dy:d + dy + h, d + dx:d + dx + w]).sum(-1)
    return out


def resize_bilinear_align_corners_np(x, h, w):
    """TF1 resize_bilinear(align_corners=True): source = dst * (in-1)/(out-1)."""
    b, ih, iw, c = x.shape
    ry = (ih - 1) / (h - 1) if h > 1 else 0.0
    rx = (iw - 1) / (w - 1) if w > 1 else 0.0
    ys, xs = np.arange(h) * ry, np.arange(w) * rx
    y0 = np.floor(ys).astype(int)
    x0 = np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, ih - 1), np.minimum(x0 + 1, iw - 1)
    fy, fx = (ys - y0)[None, :, None, None], (xs - x0)[None, None, :, None]
    top = x[:, y0][:, :, x0] * (1 - fx) + x[:, y0][:, :, x1] * fx
    bot = x[:, y1][:, :, x0] * (1 - fx) + x[:, y1][:, :, x1] * fx
    return top * (1 - fy) + bot * fy


def flow_resize_np(flow, h, w):
    out = resize_bilinear_align_corners_np(flow, h, w)
    return out * np.array([w / flow.shape[2], h / flow.shape[1]])


def conv2d_same_np(x, kernel, bias, stride=1, dilation=1):
    """TF 'SAME' conv: out = ceil(in/stride), pad_total = max((out-1)s + (k-1)d + 1 - in, 0), before = total//2."""
    b, h, w, c = x.shape
    k = kernel.shape[0]
    eff = (k - 1) * dilation + 1
    oh, ow = -(-h // stride), -(-w // stride)
    ph = max((oh - 1) * stride + eff - h, 0)
    pw = max((ow - 1) * stride + eff - w, 0)
    xp = np.pad(x, ((0, 0), (ph // 2, ph - ph // 2), (pw // 2, pw - pw // 2), (0, 0)))
    out = np.zeros((b, oh, ow, kernel.shape[3]))
    for i in range(k):
        for j in range(k):
            patch = xp[:, i * dilation:i * dilation + (oh - 1) * stride + 1:stride,
                       j * dilation:j * dilation + (ow - 1) * stride + 1:stride]
            out += patch @ kernel[i, j]
    return out + bias


def lrelu_np(x):
    return np.maximum(x, 0.2 * x)


def ddflow_forward_np(weights, img1, img2):
    """DDFlow pyramid_processing in numpy from TF1 variable names (spec section 1, 1a)."""
    def conv(x, name, stride=1, dilation=1, act=True):
        y = conv2d_same_np(x, weights[name + "/weights"], weights[name + "/biases"], stride, dilation)
        return lrelu_np(y) if act else y

    def pyramid(img):
        feats, x = {}, img
        for level in range(1, 7):
            x = conv(x, f"feature_extractor/conv{level}_1", stride=2)
            x = conv(x, f"feature_extractor/conv{level}_2")
            feats[level] = x
        return feats

    f1, f2 = pyramid(img1), pyramid(img2)
    out, flow = {}, None
    for level in (6, 5, 4, 3, 2):
        x1, x2 = f1[level], f2[level]
        flow = np.zeros(x1.shape[:3] + (2,)) if flow is None else flow_resize_np(flow, *x1.shape[1:3])
        x1n, x2n = l2n_np(x1), l2n_np(warp_np(x2, flow))
        net = np.concatenate([cost_volume_np_fast(x1n, x2n), x1n, flow], -1)
        scope = f"estimator_level_{level}"
        for i in range(1, 6):
            net = conv(net, f"{scope}/conv{i}")
        flow = conv(net, f"{scope}/conv6", act=False)
        out[f"level_{level}"] = flow
    ctx = np.concatenate([net, flow], -1)
    for i, d in enumerate((1, 2, 4, 8, 16, 1), start=1):
        ctx = conv(ctx, f"context_network/dilated_conv{i}", dilation=d)
    out["refined"] = conv(ctx, "context_network/dilated_conv7", act=False) + flow
    out["full_res"] = flow_resize_np(out["refined"], img1.shape[1], img1.shape[2])
    return out
