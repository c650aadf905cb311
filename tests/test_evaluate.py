"""Metrics against hand-computed tiny arrays, the TF1 golden scalars and known perturbations."""
import json
import os

import numpy as np
import pytest

from flow2stereo_tf.config import EvalConfig
from flow2stereo_tf.errors import ConfigError, DataError, ShapeError
from flow2stereo_tf.evaluation import loop as evaluation_loop
from flow2stereo_tf.evaluation import metrics as E
from flow2stereo_tf.evaluation import tables as T

GOLDEN = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "tf1_golden")
GOLDEN = os.environ.get("FLOW2STEREO_GOLDEN_DIR") or GOLDEN
FLIPS = "the warp's border rule, where the commands' batching moves the flows by rounding"


# A 2x3 flow case worked out by hand (u, v errors chosen so |e| is exact):
#   gt u      : [[10, 100, 0], [4, 50, 1]]
#   |error|   : [[4 (=2.4,3.2), 4, 0.5], [3, 2.4, 10]]
#   occ mask  : all but (1,1);  noc mask: (0,0), (0,1), (1,0);  fg: (0,0), (1,1), (1,2)
def _tiny_flow():
    gt = np.zeros((2, 3, 2))
    gt[..., 0] = [[10, 100, 0], [4, 50, 1]]
    err = np.zeros((2, 3, 2))
    err[0, 0] = (2.4, 3.2)
    err[0, 1] = (4, 0)
    err[0, 2] = (0, 0.5)
    err[1, 0] = (-3, 0)
    err[1, 1] = (2.4, 0)
    err[1, 2] = (0, -10)
    occ = np.array([[1, 1, 1], [1, 0, 1]], bool)
    noc = np.array([[1, 1, 0], [1, 0, 0]], bool)
    fg = np.array([[1, 0, 0], [0, 1, 1]], bool)
    return gt + err, gt, occ, noc, fg


def test_flow_metrics_hand_computed_paper_rule():
    pred, gt, occ, noc, fg = _tiny_flow()
    m = E.flow_metrics(pred, gt, occ, noc, fg)
    assert set(m) == {"EPE-all", "EPE-noc", "EPE-occ", "Fl-all", "Fl-noc", "Fl-fg", "Fl-bg"}
    # all: errors 4, 4, 0.5, 3, 10; outliers (>3 and >5 %): (0,0) 4/10, (1,2) 10/1.
    assert m["EPE-all"] == pytest.approx(21.5 / 5)
    assert m["Fl-all"] == pytest.approx(40.0)
    # noc: 4, 4, 3 -> (0,1) is 4 % of 100 and (1,0) is exactly 3 px: not outliers.
    assert m["EPE-noc"] == pytest.approx(11 / 3)
    assert m["Fl-noc"] == pytest.approx(100 / 3)
    # occ = all minus noc: (0,2) 0.5 and (1,2) 10.
    assert m["EPE-occ"] == pytest.approx(5.25)
    # fg within all: (0,0), (1,2) both outliers; bg: (0,1), (0,2), (1,0) none.
    assert m["Fl-fg"] == pytest.approx(100.0)
    assert m["Fl-bg"] == pytest.approx(0.0)


def test_flow_metrics_absolute_rule_and_missing_fg():
    pred, gt, occ, noc, _ = _tiny_flow()
    m = E.flow_metrics(pred, gt, occ, noc, outlier_rule="absolute")
    # > 3 px only: 4, 4, 10 of 5 in all; 4, 4 of 3 in noc.
    assert m["Fl-all"] == pytest.approx(60.0)
    assert m["Fl-noc"] == pytest.approx(200 / 3)
    assert m["Fl-fg"] is None and m["Fl-bg"] is None
    assert m["EPE-all"] == pytest.approx(4.3)  # EPE does not depend on the rule


def test_disparity_metrics_hand_computed():
    gt = np.array([[20.0, 100.0, np.inf], [2.0, 40.0, 0.0]])
    pred = np.array([[24.0, 104.0, 5.0], [2.5, 30.0, 7.0]])
    occ = np.array([[1, 1, 0], [1, 1, 0]], bool)
    noc = np.array([[1, 0, 0], [1, 1, 0]], bool)
    m = E.disparity_metrics(pred, gt, occ, noc)
    assert set(m) == {"EPE-all", "EPE-noc", "EPE-occ", "D1-all", "D1-noc"}
    # all: |e| = 4, 4, 0.5, 10; D1 outliers: 4/20 = 20 % yes, 4/100 no, 10/40 yes.
    assert m["EPE-all"] == pytest.approx(18.5 / 4)
    assert m["D1-all"] == pytest.approx(50.0)
    assert m["EPE-noc"] == pytest.approx(14.5 / 3)
    assert m["D1-noc"] == pytest.approx(200 / 3)
    assert m["EPE-occ"] == pytest.approx(4.0)
    m_abs = E.disparity_metrics(pred, gt, occ, noc, outlier_rule="absolute")
    assert m_abs["D1-all"] == pytest.approx(75.0)


def test_empty_regions_are_none():
    gt = np.ones((2, 2, 2))
    occ = np.ones((2, 2), bool)
    m = E.flow_metrics(gt, gt, occ, occ)  # noc == occ -> no occluded pixels
    assert m["EPE-occ"] is None
    assert m["EPE-all"] == 0.0 and m["Fl-all"] == 0.0


def test_pooled_versus_per_image():
    # Image A: 1 px, error 10 on gt 1 (outlier).  Image B: 3 px, error 3 (not > 3).
    a_gt = np.zeros((1, 1, 2)); a_gt[..., 0] = 1
    a_pred = a_gt.copy(); a_pred[..., 0] += 10
    b_gt = np.zeros((1, 3, 2)); b_gt[..., 0] = 1
    b_pred = b_gt.copy(); b_pred[..., 1] += 3
    results = {}
    for agg in ("pooled", "per_image"):
        acc = E.MetricAccumulator("flow", agg)
        acc.add(a_pred, a_gt, np.ones((1, 1), bool), np.ones((1, 1), bool))
        acc.add(b_pred, b_gt, np.ones((1, 3), bool), np.ones((1, 3), bool))
        results[agg] = acc.result()
        assert acc.count == 2
    assert results["pooled"]["EPE-all"] == pytest.approx(19 / 4)
    assert results["pooled"]["Fl-all"] == pytest.approx(25.0)
    assert results["per_image"]["EPE-all"] == pytest.approx((10 + 3) / 2)
    assert results["per_image"]["Fl-all"] == pytest.approx(50.0)
    assert results["pooled"]["EPE-occ"] is None


def test_stereo_accumulator_pooled():
    acc = E.MetricAccumulator("stereo", "pooled")
    acc.add(np.array([[11.0]]), np.array([[10.0]]), np.ones((1, 1)), np.ones((1, 1)))
    acc.add(np.array([[0.0, 0.0]]), np.array([[10.0, 10.0]]), np.ones((1, 2)), np.zeros((1, 2)))
    r = acc.result()
    assert r["EPE-all"] == pytest.approx(21 / 3)
    assert r["D1-all"] == pytest.approx(200 / 3)
    assert r["EPE-noc"] == pytest.approx(1.0) and r["D1-noc"] == 0.0
    assert r["EPE-occ"] == pytest.approx(10.0)


def test_bad_arguments():
    g = np.zeros((2, 2, 2))
    with pytest.raises(ShapeError, match="pred"):
        E.flow_metrics(np.zeros((2, 3, 2)), g, np.ones((2, 2)), np.ones((2, 2)))
    with pytest.raises(ShapeError, match="valid_noc"):
        E.flow_metrics(g, g, np.ones((2, 2)), np.ones((3, 2)))
    with pytest.raises(ConfigError):
        E.flow_metrics(g, g, np.ones((2, 2)), np.ones((2, 2)), outlier_rule="x")
    with pytest.raises(ConfigError):
        E.MetricAccumulator("flow", "mean")
    with pytest.raises(DataError):
        E.flow_metrics(np.full((2, 2, 2), np.nan), g, np.ones((2, 2)), np.ones((2, 2)))


@pytest.mark.parametrize("case", ["ddflow_128x256", "ddflow_100x200"])
def test_tf1_golden_scalars(case):
    path = os.path.join(GOLDEN, case)
    if not os.path.isdir(path):
        pytest.fail(f"TF1 golden data not found at {path} (shipped in tests/data/tf1_golden/)")
    with open(os.path.join(GOLDEN, "scalars.json")) as f:
        scalars = json.load(f)
    gt = np.load(os.path.join(path, "gt_flow.npy"))
    mask = np.load(os.path.join(path, "gt_mask.npy"))[..., 0] > 0
    est = np.load(os.path.join(path, "flow_fw_full_res.npy"))[0]
    m = E.flow_metrics(est, gt, mask, mask)
    # TF1: EPE = sum(|e| mask) / (sum(mask) + 1e-6); Fl as a fraction.
    assert m["EPE-all"] == pytest.approx(scalars[f"{case}/terms/EPE_fw_vs_gt"], rel=1e-5)
    assert m["Fl-all"] / 100 == pytest.approx(scalars[f"{case}/terms/Fl_fw_vs_gt"], rel=1e-5)
    syn = E.flow_metrics(np.load(os.path.join(path, "syn_est_flow.npy")),
                         np.load(os.path.join(path, "syn_gt_flow.npy")), mask, mask)
    assert syn["EPE-all"] == pytest.approx(scalars[f"{case}/terms/EPE_synthetic"], rel=1e-5)
    assert syn["Fl-all"] / 100 == pytest.approx(scalars[f"{case}/terms/Fl_synthetic"], rel=1e-5)


def test_perfect_and_known_perturbation_on_golden_gt():
    path = os.path.join(GOLDEN, "ddflow_128x256")
    if not os.path.isdir(path):
        pytest.fail(f"TF1 golden data not found at {path} (shipped in tests/data/tf1_golden/)")
    gt = np.load(os.path.join(path, "syn_gt_flow.npy")).astype(np.float64)  # up to ~60 px
    mask = np.load(os.path.join(path, "gt_mask.npy"))[..., 0] > 0
    m0 = E.flow_metrics(gt, gt, mask, mask)
    assert m0["EPE-all"] == 0 and m0["Fl-all"] == 0
    # A constant 3.5 px shift: EPE 3.5 everywhere; an outlier wherever 3.5 > 5 % |gt|,
    # i.e. |gt| < 70 px; under the absolute rule every pixel is an outlier.
    shifted = gt + np.array([0.0, 3.5])
    m = E.flow_metrics(shifted, gt, mask, mask)
    assert m["EPE-all"] == pytest.approx(3.5)
    expected = 100.0 * (np.hypot(gt[..., 0], gt[..., 1])[mask] < 70.0).mean()
    assert m["Fl-all"] == pytest.approx(expected)
    assert E.flow_metrics(shifted, gt, mask, mask, outlier_rule="absolute")["Fl-all"] == 100.0
    # 2.9 px is never an outlier.
    assert E.flow_metrics(gt + [2.9, 0], gt, mask, mask)["Fl-all"] == 0.0


class _Sample:
    def __init__(self, name, arrays):
        self.name, self._a = name, arrays

    def load(self):
        return self._a


def _toy_samples():
    rng = np.random.RandomState(0)
    out = []
    for i in range(2):
        h, w = 6, 8
        img = rng.randint(0, 255, (h, w, 3)).astype(np.uint8)
        flow = np.zeros((h, w, 2), np.float32); flow[..., 0] = 4.0 + i
        disp = np.full((h, w), 10.0, np.float32)
        ones = np.ones((h, w), bool)
        out.append(_Sample(f"{i:06d}", {
            "image_1": img, "image_2": img, "image_3": img,
            "image_4": img, "flow_gt": flow, "flow_valid_occ": ones,
            "flow_valid_noc": ones, "disp_gt": disp, "disp_valid_occ": ones,
            "disp_valid_noc": ones, "fg_mask": None}))
    return out


def test_evaluate_predictor_schema_and_sign_convention():
    samples = _toy_samples()
    calls = []

    def fn(a, b):
        calls.append(1)
        f = np.zeros(a.shape[:2] + (2,), np.float32)
        f[..., 0] = -10.0  # as a stereo map: d = -u = 10 = gt; as flow: error 14 / 15
        return f

    r = evaluation_loop.evaluate_predictor(fn, samples, EvalConfig(aggregation="per_image"),
                             dataset="toy", progress=False, label="const")
    assert set(r) == {"flow", "stereo", "protocol"}
    assert set(r["flow"]) == set(E.FLOW_KEYS) and set(r["stereo"]) == set(E.STEREO_KEYS)
    assert r["stereo"]["EPE-all"] == 0.0 and r["stereo"]["D1-all"] == 0.0
    assert r["flow"]["EPE-all"] == pytest.approx(14.5)
    assert r["flow"]["Fl-all"] == 100.0 and r["flow"]["Fl-fg"] is None
    assert r["protocol"]["num_images"] == 2 and r["protocol"]["aggregation"] == "per_image"
    assert r["protocol"]["dataset"] == "toy"
    assert len(calls) == 4
    json.dumps(r)  # JSON-able, None -> null
    # Stereo only:
    r2 = evaluation_loop.evaluate_predictor(None, samples, stereo_fn=fn, progress=False)
    assert r2["flow"]["EPE-all"] is None and r2["stereo"]["EPE-all"] == 0.0
    with pytest.raises(DataError):
        evaluation_loop.evaluate_predictor(fn, [], progress=False)


def test_a_per_sample_predictor_sees_the_sample_not_just_its_images():
    """Two samples with the same images but different ground truth: a predictor of the sample
    (here: its own ground truth, the stereo map as the flow (-d, 0)) scores 0 on both, which no
    predictor of the images alone could; None skips a map."""
    samples = _toy_samples()
    loaded = dict(samples[0].load())  # sample 0's images
    loaded["flow_gt"] = loaded["flow_gt"] + 3.0
    loaded["disp_gt"] = loaded["disp_gt"] * 2.0
    samples[1] = _Sample("000001", loaded)
    seen = []

    def predict(d, kind):
        seen.append(kind)
        if kind == "flow":
            return d["flow_gt"]
        return np.stack([-d["disp_gt"], np.zeros_like(d["disp_gt"])], axis=-1)

    r = evaluation_loop.evaluate_samples(predict, samples, progress=False, label="gt")
    assert r["flow"]["EPE-all"] == 0.0 and r["stereo"]["EPE-all"] == 0.0
    assert r["protocol"]["num_flow_images"] == 2 and r["protocol"]["num_stereo_images"] == 2
    assert sorted(seen) == ["flow", "flow", "stereo", "stereo"]
    only_stereo = evaluation_loop.evaluate_samples(
        lambda d, kind: None if kind == "flow" else predict(d, kind), samples, progress=False)
    assert only_stereo["flow"]["EPE-all"] is None and only_stereo["protocol"]["num_flow_images"] == 0
    assert only_stereo["stereo"]["EPE-all"] == 0.0


def test_synthetic_world_perfect_and_perturbed(tmp_path):
    """Exact synthetic ground truth -> 0; gt + 4 px -> EPE 4 and Fl = share of |gt| < 80."""
    try:
        from flow2stereo_tf.data import datasets
        from flow2stereo_tf.data.synthetic import render_world
    except ImportError as e:
        pytest.skip(f"synthetic world not available: {e}")
    render_world(str(tmp_path), scenes=2, size=(64, 128), seed=0, correspondences="none")
    samples = datasets.eval_samples(str(tmp_path), "synthetic")
    acc0 = E.MetricAccumulator("flow")
    acc4 = E.MetricAccumulator("flow")
    d0 = E.MetricAccumulator("stereo")
    small = total = 0
    for s in samples:
        d = s.load()
        gt, occ, noc = d["flow_gt"], d["flow_valid_occ"], d["flow_valid_noc"]
        acc0.add(gt, gt, occ, noc, d.get("fg_mask"))
        acc4.add(gt + np.array([4.0, 0.0]), gt, occ, noc)
        mag = np.hypot(gt[..., 0], gt[..., 1])[occ > 0]
        small += int((mag < 80).sum()); total += mag.size
        d0.add(d["disp_gt"], d["disp_gt"], d["disp_valid_occ"], d["disp_valid_noc"])
    r0, r4 = acc0.result(), acc4.result()
    assert r0["EPE-all"] == 0 and r0["Fl-all"] == 0 and d0.result()["D1-all"] == 0
    assert r4["EPE-all"] == pytest.approx(4.0)
    assert r4["Fl-all"] == pytest.approx(100.0 * small / total)
    assert r0["Fl-fg"] == 0 and r0["Fl-bg"] == 0  # the world writes an obj_map
    # Zero flow through the evaluation loop: EPE = mean |gt| (pooled over all pixels).
    from flow2stereo_tf.evaluation.baselines import zero_flow_predictor
    r = evaluation_loop.evaluate_predictor(zero_flow_predictor(), samples, dataset="synthetic", progress=False)
    loads = [s.load() for s in samples]
    mags = np.concatenate([np.linalg.norm(d["flow_gt"].astype(np.float64), axis=-1)
                           [d["flow_valid_occ"]] for d in loads])
    disps = np.concatenate([d["disp_gt"][d["disp_valid_occ"]] for d in loads]).astype(np.float64)
    assert r["flow"]["EPE-all"] == pytest.approx(mags.mean(), rel=1e-9)
    assert r["stereo"]["EPE-all"] == pytest.approx(disps.mean(), rel=1e-9)


# ------------------------------------------------------------------ tables
def _result(epe, fl, dataset="kitti2015", agg="pooled"):
    flow = {k: None for k in E.FLOW_KEYS}
    flow.update({"EPE-all": epe, "EPE-noc": epe / 2, "Fl-all": fl, "Fl-noc": fl / 2})
    stereo = {k: None for k in E.STEREO_KEYS}
    stereo.update({"EPE-all": 1.0, "D1-all": 5.1234})
    return {"flow": flow, "stereo": stereo,
            "protocol": {"dataset": dataset, "aggregation": agg, "outlier_rule": "paper",
                         "num_images": 200, "inference_size": [384, 1280]}}


def test_table_text_has_paper_columns_and_protocol():
    rows = [("Ours+Lp", _result(4.41, 14.18)), ("Zero flow", _result(30.0, 90.0))]
    text = T.format_table(rows, title="KITTI 2015")
    lines = text.splitlines()
    assert "aggregation: pooled" in lines[1] and "kitti2015" in lines[1]
    header = lines[3]
    for col in ("EPE-all", "EPE-noc", "EPE-occ", "Fl-all", "Fl-noc", "D1-all", "D1-noc"):
        assert col in header
    assert "Fl-fg" not in header  # no row has fg numbers
    row = lines[5]
    assert "4.41" in row and "14.18%" in row and "7.09%" in row and "--" in row
    assert "5.12%" in row
    mixed = T.format_table([("a", _result(1, 1)), ("b", _result(1, 1, agg="per_image"))])
    assert "MIXED" in mixed.splitlines()[0]


def test_writers_round_trip(tmp_path):
    rows = [("Ours & co_1", _result(4.41, 14.18))]
    paths = T.write_all(str(tmp_path), "eval_kitti2015", rows, title="t")
    back = T.read_json(paths["json"])
    assert back["flow"]["EPE-all"] == 4.41 and back["flow"]["EPE-occ"] is None
    csv_text = open(paths["csv"]).read().splitlines()
    assert csv_text[0].startswith("name,dataset,num_images,aggregation")
    assert "flow/EPE-all" in csv_text[0] and "4.41" in csv_text[1]
    tex = open(paths["tex"]).read()
    assert "Ours \\& co\\_1 & 4.41 & 2.21 & -- & 14.18\\% & 7.09\\%" in tex
    md = open(paths["md"]).read()
    assert "| Ours & co_1 | 4.41 |" in md
    with pytest.raises(DataError):
        T.read_json(str(tmp_path / "missing.json"))


# ------------------------------------------------ CLI, submission (tiny KITTI trees)
def _write_tree(root, dataset="kitti2015", split="training", scenes=2, h=64, w=128, seed=0):
    """A KITTI-layout tree of random images with random ground truth."""
    from flow2stereo_tf.data import io
    tree, (left, right), gt = {"kitti2015": ("data_scene_flow", ("image_2", "image_3"), True),
                               "kitti2012": ("data_stereo_flow", ("colored_0", "colored_1"),
                                             True)}[dataset]
    rng = np.random.RandomState(seed)
    base = os.path.join(root, tree, split)
    for s in range(scenes):
        n = f"{s:06d}"
        for cam in (left, right):
            os.makedirs(os.path.join(base, cam), exist_ok=True)
            for fr in (10, 11):
                io.write_image(os.path.join(base, cam, f"{n}_{fr}.png"),
                               rng.randint(0, 255, (h, w, 3)).astype(np.uint8))
        if split != "training":
            continue
        valid = rng.rand(h, w) > 0.3
        noc = valid & (rng.rand(h, w) > 0.2)
        flow = (rng.randn(h, w, 2) * 5).astype(np.float32)
        disp = (rng.rand(h, w) * 20 + 1).astype(np.float32)
        files = {"flow_occ": (io.write_flow_png, flow, valid), "flow_noc": (io.write_flow_png, flow, noc),
                 "disp_occ_0": (io.write_disp_png, disp, valid),
                 "disp_noc_0": (io.write_disp_png, disp, noc),
                 "disp_occ_1": (io.write_disp_png, disp, valid),
                 "disp_noc_1": (io.write_disp_png, disp, noc)}
        for sub, (fn, arr, m) in files.items():
            os.makedirs(os.path.join(base, sub), exist_ok=True)
            fn(os.path.join(base, sub, f"{n}_10.png"), arr, m)
        os.makedirs(os.path.join(base, "obj_map"), exist_ok=True)
        io.write_image(os.path.join(base, "obj_map", f"{n}_10.png"),
                       (rng.rand(h, w) > 0.7).astype(np.uint8))
    return root


def test_eval_and_predict_cli_end_to_end(tmp_path, capsys, draw, gap):
    pytest.importorskip("tensorflow")
    import tensorflow as tf

    from flow2stereo_tf import load_model, predict_flow
    from flow2stereo_tf.cli import main
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.data import io
    from flow2stereo_tf.data.datasets import eval_samples
    from flow2stereo_tf.networks.model_io import build_model, save_model
    root = _write_tree(str(tmp_path / "kitti"))
    cfg = Config().override({"eval.height": 0, "eval.width": 0, "eval.aggregation": "per_image"})
    ini = str(tmp_path / "eval.ini")
    cfg.to_ini(ini)
    tf.keras.utils.set_random_seed(draw)
    model_dir = save_model(build_model(cfg), cfg, str(tmp_path / "model"))
    out_json = str(tmp_path / "r.json")
    rc = main(["eval", "--dataset", "kitti2015", "--root", root, "--checkpoint", model_dir,
               "--config", ini, "--json", out_json, "--no-progress"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "aggregation: per_image" in printed and "Fl-fg" in printed
    for ext in ("json", "csv", "md", "tex", "txt"):
        assert os.path.isfile(os.path.join(model_dir, f"eval_kitti2015.{ext}"))
    r = T.read_json(out_json)
    assert set(r["flow"]) == set(E.FLOW_KEYS) and set(r["stereo"]) == set(E.STEREO_KEYS)
    assert r["flow"]["Fl-fg"] is not None and r["protocol"]["num_images"] == 2
    assert r["protocol"]["aggregation"] == "per_image"
    # The CLI's numbers are the metrics of predict_flow's output (independent recomputation).
    model = load_model(model_dir)
    acc = E.MetricAccumulator("flow", "per_image")
    for s in eval_samples(root, "kitti2015"):
        d = s.load()
        acc.add(predict_flow(model, d["image_1"], d["image_3"], height=0, width=0),
                d["flow_gt"], d["flow_valid_occ"], d["flow_valid_noc"], d["fg_mask"])
    gap.allclose("EPE-all, eval CLI vs predict_flow's metrics", r["flow"]["EPE-all"], acc.result()["EPE-all"],
                 1e-5, 0.0, FLIPS)
    # predict: .flo, KITTI PNG and colour images; --stereo adds the disparity.
    img = os.path.join(root, "data_scene_flow", "training", "image_2")
    out = str(tmp_path / "pred")
    assert main(["predict", os.path.join(img, "000000_10.png"), os.path.join(img, "000000_11.png"),
                 "--checkpoint", model_dir, "--out", out, "--stereo",
                 "--precision", "float32"]) == 0  # explicit, whatever auto picks
    for f in ("flow.flo", "flow.png", "flow_color.png", "disparity.png", "disparity_color.png"):
        assert os.path.isfile(os.path.join(out, f)), f
    flo = io.read_flo(os.path.join(out, "flow.flo"))
    ref = predict_flow(model, io.read_image(os.path.join(img, "000000_10.png")),
                       io.read_image(os.path.join(img, "000000_11.png")), height=0, width=0)
    gap.check(".flo, max |predict CLI - predict_flow| px", np.abs(flo - ref).max(), 1e-5, FLIPS)
    disp, _ = io.read_disp_png(os.path.join(out, "disparity.png"))
    gap.quantised("disparity PNG, max |predict CLI - predict_flow|", disp, np.maximum(-ref[..., 0], 0),
                  1 / 256, 1 / 512, FLIPS)
    # A user mistake: a one-line error and exit status 2.
    assert main(["eval", "--dataset", "kitti2012", "--root", root, "--checkpoint", model_dir]) == 2
    assert "kitti2012" in capsys.readouterr().err


@pytest.mark.parametrize("dataset,flow_arc,disp_arc", [
    ("kitti2015", "flow/000001_10.png", "disp_0/000001_10.png"),
    ("kitti2012", "000001_10.png", "000001_10.png")])
def test_submission_layout(tmp_path, dataset, flow_arc, disp_arc):
    import zipfile

    from flow2stereo_tf.data import io
    from flow2stereo_tf.data.datasets import test_samples
    from flow2stereo_tf.evaluation.submission import write_submission
    root = _write_tree(str(tmp_path / "k"), dataset, "testing", scenes=2, h=8, w=16)

    def fn(a, b):
        f = np.zeros(a.shape[:2] + (2,), np.float32)
        f[..., 0], f[..., 1] = -7.25, 1.5
        return f

    out = str(tmp_path / "sub")
    paths = write_submission(fn, test_samples(root, dataset), out, dataset, progress=False)
    disp_dir = "disp_0" if dataset == "kitti2015" else "disp"
    assert paths["flow_dir"] == os.path.join(out, "flow")
    assert paths["disp_dir"] == os.path.join(out, disp_dir)
    flow, valid = io.read_flow_png(os.path.join(out, "flow", "000001_10.png"))
    assert valid.all() and np.allclose(flow[..., 0], -7.25) and np.allclose(flow[..., 1], 1.5)
    disp, dvalid = io.read_disp_png(os.path.join(out, disp_dir, "000001_10.png"))
    assert dvalid.all() and np.allclose(disp, 7.25)
    with zipfile.ZipFile(paths["flow_zip"]) as z:
        assert sorted(z.namelist())[-1] == flow_arc and len(z.namelist()) == 2
    with zipfile.ZipFile(paths["stereo_zip"]) as z:
        assert sorted(z.namelist())[-1] == disp_arc
    assert os.path.basename(paths["flow_zip"]) == f"{dataset}_flow.zip"


def _constant_flow(a, b):
    f = np.zeros(a.shape[:2] + (2,), np.float32)
    f[..., 0] = -3.0
    return f


@pytest.mark.parametrize("dataset, disp_dir", [("kitti2015", "disp_0"), ("kitti2012", "disp")])
def test_a_second_submission_with_fewer_scenes_leaves_none_of_the_firsts(tmp_path, dataset, disp_dir):
    import zipfile

    from flow2stereo_tf.data.datasets import test_samples
    from flow2stereo_tf.evaluation.submission import write_submission
    out, logs = str(tmp_path / "sub"), []
    first = _write_tree(str(tmp_path / "a"), dataset, "testing", scenes=3, h=8, w=16)
    write_submission(_constant_flow, test_samples(first, dataset), out, dataset, progress=False)
    assert sorted(os.listdir(os.path.join(out, "flow"))) == [f"00000{k}_10.png" for k in range(3)]
    second = _write_tree(str(tmp_path / "b"), dataset, "testing", scenes=2, h=8, w=16, seed=1)
    paths = write_submission(_constant_flow, test_samples(second, dataset), out, dataset, progress=False,
                             log=logs.append)
    for folder, zip_key in (("flow", "flow_zip"), (disp_dir, "stereo_zip")):
        assert sorted(os.listdir(os.path.join(out, folder))) == ["000000_10.png", "000001_10.png"]
        with zipfile.ZipFile(paths[zip_key]) as z:
            assert sorted(os.path.basename(n) for n in z.namelist()) == ["000000_10.png", "000001_10.png"]
    assert len(logs) == 1 and "removed 2 result PNG(s) of an earlier submission" in logs[0], logs


@pytest.mark.parametrize("missing, what", [("image_2/000001_11.png", "left frame 11"),
                                           ("image_3/000001_10.png", "right frame 10")])
def test_a_submission_with_a_test_frame_missing_is_refused_before_anything_is_written(tmp_path, missing, what):
    from flow2stereo_tf.data.datasets import test_samples
    from flow2stereo_tf.errors import DataError
    from flow2stereo_tf.evaluation.submission import write_submission
    root = _write_tree(str(tmp_path / "k"), "kitti2015", "testing", scenes=3, h=8, w=16)
    os.remove(os.path.join(root, "data_scene_flow", "testing", missing))
    out = tmp_path / "sub"
    with pytest.raises(DataError, match=rf"without a frame their result needs: 000001 \({what}\)") as info:
        write_submission(_constant_flow, test_samples(root, "kitti2015"), str(out), "kitti2015", progress=False)
    assert "\n" not in str(info.value) and not out.exists()


def test_submit_cli_writes_the_predictions_of_the_model(tmp_path, capsys, draw, gap):
    """``flow2stereo submit``: the PNGs hold predict_flow's flow and max(-u, 0) of its
    left->right flow (recomputed here), at the [eval] size of --config, plus the zips."""
    import zipfile

    from flow2stereo_tf import load_model, predict_flow
    from flow2stereo_tf.cli import build_parser, main
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.data import io
    from flow2stereo_tf.networks.model_io import build_model, save_model
    assert "submit" in build_parser().format_help()
    import tensorflow as tf
    root = _write_tree(str(tmp_path / "k"), "kitti2015", "testing", scenes=1, h=64, w=128)
    cfg = Config().override({"eval.height": 0, "eval.width": 0})
    ini = str(tmp_path / "eval.ini")
    cfg.to_ini(ini)
    tf.keras.utils.set_random_seed(draw)
    model_dir = save_model(build_model(cfg), cfg, str(tmp_path / "model"))
    out = str(tmp_path / "sub")
    assert main(["submit", "--dataset", "kitti2015", "--root", root, "--checkpoint", model_dir,
                 "--out", out, "--config", ini, "--no-progress"]) == 0
    assert "stereo_zip" in capsys.readouterr().out
    model = load_model(model_dir)
    img = os.path.join(root, "data_scene_flow", "testing", "image_")
    left, left1, right = (io.read_image(f"{img}{cam}/000000_{fr}.png")
                          for cam, fr in (("2", 10), ("2", 11), ("3", 10)))
    flow, _ = io.read_flow_png(os.path.join(out, "flow", "000000_10.png"))
    gap.quantised("flow PNG, max |submit - predict_flow|", flow,
                  predict_flow(model, left, left1, height=0, width=0), 1 / 64, 1 / 128, FLIPS)
    disp, _ = io.read_disp_png(os.path.join(out, "disp_0", "000000_10.png"))
    u = predict_flow(model, left, right, height=0, width=0)[..., 0]
    gap.quantised("disparity PNG, max |submit - predict_flow|", disp, np.maximum(-u, 0), 1 / 256, 1 / 512,
                  FLIPS)
    with zipfile.ZipFile(os.path.join(out, "kitti2015_stereo.zip")) as z:
        assert z.namelist() == ["disp_0/000000_10.png"]
    # what made it: the model by its digest, the settings, the three frames it read by content
    import hashlib

    from flow2stereo_tf.storage import model_identity
    record = json.load(open(os.path.join(out, "submission.json")))
    assert record["model"]["sha256"] == model_identity(model_dir)["sha256"]
    assert record["settings"] == {"dataset": "kitti2015", "height": 0, "width": 0, "resize_method": "bilinear"}
    assert [i["sha256"] for i in record["inputs"]] == [
        hashlib.sha256(open(f"{img}{cam}/000000_{fr}.png", "rb").read()).hexdigest()
        for cam, fr in (("2", 10), ("3", 10), ("2", 11))]
    # A user mistake: one line, exit status 2.
    assert main(["submit", "--dataset", "kitti2012", "--root", root, "--checkpoint", model_dir,
                 "--out", out]) == 2
    assert "kitti2012" in capsys.readouterr().err


@pytest.mark.parametrize("dataset, config_size, size, expected", [
    ("kitti2015", None, None, (384, 1280)),    # the dataset's own default
    ("synthetic", None, None, (0, 0)),         # the world at its own size
    ("synthetic", (128, 256), None, (128, 256)),  # the config file names a size
    ("kitti2012", (128, 256), (64, 192), (64, 192)),  # the command line wins
])
def test_evaluation_size_policy(tmp_path, dataset, config_size, size, expected):
    from flow2stereo_tf.evaluation.size_policy import evaluation_config
    ini = str(tmp_path / "eval.ini")
    with open(ini, "w") as f:
        f.write("[eval]\naggregation = per_image\n")
        if config_size:
            f.write(f"height = {config_size[0]}\nwidth = {config_size[1]}\n")
    cfg = evaluation_config(dataset, ini, size, {"outlier_rule": "absolute", "resize_method": None})
    assert (cfg.height, cfg.width) == expected
    assert (cfg.aggregation, cfg.outlier_rule, cfg.resize_method) == ("per_image", "absolute", "bilinear")
    with pytest.raises(ShapeError, match="--height/--width"):
        evaluation_config(dataset, ini, (100, 200))
