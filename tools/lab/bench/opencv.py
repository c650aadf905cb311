"""The benchmark's OpenCV group: DIS flow and StereoSGBM, a reference point."""
from __future__ import annotations

import cv2
import numpy as np

from tools.lab.bench.rows import row, sid
from tools.lab.bench.timing import median_ms


def opencv_rows(args, want):
    h, w = args.size[0]
    s = sid(args.size[0])
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur((rng.random((h, w + 8)) * 255).astype(np.uint8), (5, 5), 1.0)
    a, b = base[:, 4:4 + w].copy(), base[:, 1:1 + w].copy()
    rows = []
    if want(f"opencv_dis_{s}"):
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        rows.append(row(f"opencv_dis_{s}", f"OpenCV DIS-medium flow {s}",
                        ms=median_ms(lambda: dis.calc(a, b, None), args.repeats, warmup=1),
                        note=f"{cv2.getNumThreads()} threads"))
    if want(f"opencv_sgbm_{s}"):
        disp = max(16, min(128, (w - 1) // 16 * 16))  # 128, fewer for tiny smoke-run widths
        sgbm = cv2.StereoSGBM_create(0, disp, 5, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
        rows.append(row(f"opencv_sgbm_{s}", f"OpenCV StereoSGBM-3way {disp} disp {s}",
                        ms=median_ms(lambda: sgbm.compute(a, b), args.repeats, warmup=1)))
    return rows
