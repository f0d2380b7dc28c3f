"""Backbones, Edge Boxes sections, the LDD descriptor and matching, baselines, LDDModel, ldd-eval."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from conftest import shared_path

from maps.errors import DataError
from observation_models.images.backbones import (
    AlexNetConv3,
    EfficientNetLite0,
    OnnxBackbone,
    TinyConvNet,
    load_backbone,
)
from observation_models.images.baselines import CLM, CWI, GIST, DenseSIFT, clm_similarity
from observation_models.images.ldd import LDD_25, LDDConfig, LDDExtractor, achlioptas_matrix
from observation_models.images.proposals import (
    EdgeBoxProposer,
    boxes_in_sections,
    check_image,
    gradient_edges,
    read_image,
    section_bounds,
    vanishing_point_x,
)
from observation_models.ldd_matching import LDDescriptor, PackedDescriptors, similarity_matrix
from observation_models.ldd_model import LDDModel, fit_softmax_temperature


def scene(seed: int, w: int = 160, h: int = 120) -> np.ndarray:
    """A drawn 'street': random rectangles (windows, doors) on a gradient background."""
    rng = np.random.default_rng(seed)
    img = np.tile(np.linspace(60, 140, w, dtype=np.float32)[None, :, None], (h, 1, 3)).astype(np.uint8)
    for _ in range(14):
        x, y = int(rng.integers(0, w - 20)), int(rng.integers(0, h - 20))
        bw, bh = int(rng.integers(8, 30)), int(rng.integers(8, 30))
        colour = tuple(int(c) for c in rng.integers(0, 255, 3))
        cv2.rectangle(img, (x, y), (min(w - 1, x + bw), min(h - 1, y + bh)), colour, -1)
    return img


@pytest.fixture(scope="module")
def tiny() -> TinyConvNet:
    return load_backbone("tiny", device="cpu")


# ----------------------------------------------------------------- backbones
def test_tiny_backbone_shapes(tiny):
    fmap, pooled = tiny(tiny.preprocess([scene(0), scene(1)]))
    assert fmap.shape == (2, 32, 8, 8) and pooled.shape == (2, 32)
    assert torch.allclose(pooled, fmap.mean(dim=(2, 3)))


def test_alexnet_conv3_random_weights_roundtrip(tmp_path):
    net = AlexNetConv3()
    fmap, pooled = net(net.preprocess([scene(0)]))
    assert fmap.shape == (1, 384, 13, 13) and pooled.shape == (1, 384)
    # a torchvision-style state dict (with classifier keys, which are ignored) loads and reproduces the output
    state = {k: v.clone() for k, v in net.state_dict().items()}
    state["classifier.1.weight"] = torch.zeros(4096, 9216)
    path = tmp_path / "alexnet.pth"
    torch.save(state, path)
    loaded = load_backbone("alexnet", path, device="cpu")
    assert torch.allclose(loaded(loaded.preprocess([scene(0)]))[0], fmap.detach(), atol=1e-5)


def test_wrong_architecture_weights_name_the_file(tmp_path):
    bad = tmp_path / "resnet.pth"
    torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7)}, bad)
    with pytest.raises(DataError, match="resnet.pth.*AlexNet"):
        load_backbone("alexnet", bad, device="cpu")
    shapes = tmp_path / "alex_wrong.pth"
    state = AlexNetConv3().state_dict()
    state["features.6.weight"] = torch.zeros(256, 192, 3, 3)
    torch.save(state, shapes)
    with pytest.raises(DataError, match="alex_wrong.pth.*shape mismatch"):
        load_backbone("alexnet", shapes, device="cpu")
    with pytest.raises(DataError, match="EfficientNet-Lite0"):
        EfficientNetLite0(weights=bad)
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(DataError, match="junk.pth"):
        load_backbone("alexnet", junk, device="cpu")
    with pytest.raises(DataError, match="needs a weights file"):
        load_backbone("alexnet", device="cpu")


def test_onnx_alexnet_through_opencv_dnn(tmp_path):
    pytest.importorskip("onnx")
    net = AlexNetConv3(input_size=67).eval()  # small input keeps the export and DNN run fast
    path = tmp_path / "alexnet_conv3.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(net.features, torch.zeros(1, 3, 67, 67), str(path), dynamo=False,
                          input_names=["x"], output_names=["conv3"])
    onnx_net = load_backbone("alexnet", path, input_size=67)
    assert isinstance(onnx_net, OnnxBackbone) and onnx_net.channels == 384
    x = net.preprocess([scene(3)])
    with torch.no_grad():
        ref = net(x)[0]
    assert torch.allclose(onnx_net(x)[0], ref, atol=1e-3)
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"\x00garbage")
    with pytest.raises(DataError, match="broken.onnx"):
        load_backbone("alexnet", broken)


def test_efficientnet_pretrained_block8_map():
    net = load_backbone(device="cpu", input_size=96)
    assert net.pretrained and net.channels == 112
    fmap, pooled = net(net.preprocess([scene(0)]))
    assert fmap.shape == (1, 112, 6, 6)
    assert torch.isfinite(pooled).all() and pooled.abs().sum() > 0


# -------------------------------------------------------- proposals, sections
def test_sections_overlap_half_and_follow_the_centre():
    b = section_bounds(160)
    np.testing.assert_allclose(b, [[0, 80], [40, 120], [80, 160]])
    shifted = section_bounds(160, 60.0)
    np.testing.assert_allclose(shifted[1], [20, 100])
    assert shifted[0, 0] == 0 and shifted[2, 1] == 140
    np.testing.assert_allclose(section_bounds(160, 0.0)[1], [0, 80])  # clamped into the image


def test_boxes_counted_only_wholly_inside_a_section():
    boxes = np.array([[0, 0, 30, 10], [70, 0, 20, 10], [100, 0, 50, 10], [30, 0, 60, 10]])
    picks = boxes_in_sections(boxes, section_bounds(160), (2, 2, 2))
    assert [p.tolist() for p in picks] == [[0], [1], [2]]  # box 3 straddles every section border
    assert [len(p) for p in boxes_in_sections(np.tile(boxes[:1], (5, 1)), section_bounds(160), (2, 3, 2))] == [2, 0, 0]


def test_gradient_edges_and_edge_boxes_on_drawn_scene():
    img = scene(1)
    edges, orient = gradient_edges(img)
    assert edges.dtype == np.float32 and edges.max() <= 1.0 and (edges > 0.05).mean() < 0.3
    assert orient.min() >= 0 and orient.max() < np.pi + 1e-6
    boxes, scores = EdgeBoxProposer(max_boxes=50).propose(img)
    assert 0 < len(boxes) <= 50 and np.all(np.diff(scores) <= 1e-6)
    assert np.all(boxes[:, 0] >= 0) and np.all(boxes[:, 0] + boxes[:, 2] <= img.shape[1])


def test_vanishing_point_of_a_drawn_corridor():
    img = np.full((120, 160, 3), 200, np.uint8)
    vp = (110, 55)
    for end in [(0, 0), (0, 119), (159, 0), (159, 119), (0, 30), (159, 100)]:
        cv2.line(img, end, vp, (0, 0, 0), 2)
    assert abs(vanishing_point_x(img) - vp[0]) < 6
    assert vanishing_point_x(np.full((120, 160, 3), 128, np.uint8)) is None


def test_bad_images(tmp_path):
    with pytest.raises(DataError, match="missing.jpg"):
        read_image(tmp_path / "missing.jpg")
    (tmp_path / "bad.jpg").write_bytes(b"not an image")
    with pytest.raises(DataError, match="bad.jpg"):
        read_image(tmp_path / "bad.jpg")
    with pytest.raises(DataError, match="smaller than a section"):
        check_image(np.zeros((20, 200, 3), np.uint8), "thin.png")


# ------------------------------------------------------------ descriptor, match
def test_achlioptas_matrix_is_sparse_ternary_and_seeded():
    m = achlioptas_matrix(300, 64, 0)
    vals = np.unique(np.round(m * np.sqrt(64 / 3.0)).astype(int))
    assert set(vals.tolist()) <= {-1, 0, 1}
    assert abs((m == 0).mean() - 2 / 3) < 0.03
    np.testing.assert_array_equal(m, achlioptas_matrix(300, 64, 0))
    assert not np.array_equal(m, achlioptas_matrix(300, 64, 1))


def test_ldd_descriptor_counts_and_self_similarity(tiny):
    ex = LDDExtractor(tiny, LDDConfig(counts=LDD_25, crop_size=32, dim=128))
    d = ex.describe(scene(2), "scene2")
    assert len(d.features) == 3 and all(c <= k for c, k in zip(d.counts, LDD_25)) and sum(d.counts) > 0
    for f in d.features:
        assert f.shape[1] == 128
        np.testing.assert_allclose(np.linalg.norm(f, axis=1), 1.0, rtol=1e-5)
    other = ex.describe(scene(7), "scene7")
    assert 1.0 - 1e-5 <= _similarity(d, d) <= 3.0 + 1e-5 and _similarity(d, d) > _similarity(d, other)
    # batched crops give the same descriptor as the naive per-crop loop
    naive = ex.describe(scene(2), "scene2", batched=False)
    for a, b in zip(d.features, naive.features):
        np.testing.assert_allclose(a, b, atol=1e-4)


def test_ldd_matching_prefers_the_same_place(tiny):
    ex = LDDExtractor(tiny, LDDConfig(crop_size=32, dim=128))
    places = [scene(s) for s in range(4)]
    rng = np.random.default_rng(0)
    queries = [np.clip(p.astype(np.int16) + rng.integers(-12, 12, p.shape), 0, 255).astype(np.uint8)
               for p in places]
    sim = similarity_matrix([ex.describe(q) for q in queries], [ex.describe(p) for p in places])
    assert sim.shape == (4, 4) and (sim.argmax(axis=1) == np.arange(4)).all()


def _desc(feats, boxes):
    return LDDescriptor([np.asarray(f, np.float32).reshape(-1, 4) for f in feats],
                        [np.asarray(b, np.int32).reshape(-1, 4) for b in boxes], 0.0)


def test_best_pair_rule_sums_sections_without_reusing_a_landmark():
    e = np.eye(4, dtype=np.float32)
    box = [[0, 0, 5, 5], [50, 0, 5, 5], [90, 0, 5, 5]]
    # query: landmark A (box 1) sits in the left and centre sections (overlap), B only in the right one
    a = _desc([e[[0]], e[[0]], e[[2]]], [[box[1]], [box[1]], [box[2]]])
    b = _desc([e[[0]], [0.6, 0.8, 0, 0], e[[2]]], [[box[0]], [box[1]], [box[2]]])
    # best pairs: left A-b0 = 1, right B-b2 = 1; the centre pair would reuse A -> 0
    assert _similarity(a, b) == pytest.approx(2.0)
    # without the shared box the centre section contributes its best pair, cos 0.6
    a2 = _desc([e[[0]], e[[0]], e[[2]]], [[box[0]], [box[1]], [box[2]]])
    assert _similarity(a2, b) == pytest.approx(2.6)
    empty = _desc([[], [], []], [[], [], []])
    assert _similarity(a, empty) == 0.0
    packed = PackedDescriptors.pack([a, b, empty])
    assert packed.counts.tolist() == [[1, 1, 1], [1, 1, 1], [0, 0, 0]]
    assert packed.ids[0, :, 0].tolist() == [0, 0, 1]  # the shared box keeps one id


def test_greedy_mean_rule_uses_each_landmark_once():
    e = np.eye(4, dtype=np.float32)
    a = _desc([e[[0, 1]], [], e[[2]]], [[[0, 0, 5, 5], [5, 0, 5, 5]], [], [[90, 0, 5, 5]]])
    b = _desc([e[[0, 0]], e[[1]], e[[2]]], [[[0, 0, 5, 5], [9, 0, 5, 5]], [[50, 0, 5, 5]], [[90, 0, 5, 5]]])
    # section 0: (a0, b0) = 1, then a1 must take b1 (cos 0) -> mean 0.5; section 1 empty on one side -> 0
    assert _similarity(a, b, "greedy-mean") == pytest.approx(0.5 + 0.0 + 1.0)
    with pytest.raises(DataError, match="matching rule"):
        _similarity(a, b, "hungarian")


def test_empty_proposal_set_is_an_error(tiny):
    ex = LDDExtractor(tiny, LDDConfig(crop_size=32, dim=64))
    with pytest.raises(DataError, match="blank.png.*no proposal"):
        ex.describe(np.full((120, 160, 3), 90, np.uint8), "blank.png")


def test_descriptor_cache_roundtrip(tiny, tmp_path):
    from evaluation.ldd.place_recognition import describe_all

    path = tmp_path / "a.png"
    cv2.imwrite(str(path), scene(5))
    ex = LDDExtractor(tiny, LDDConfig(crop_size=32, dim=64))
    (d1,) = describe_all(ex, [path], tmp_path / "cache", "test")
    files = list((tmp_path / "cache").rglob("*.npz"))
    assert len(files) == 1
    (d2,) = describe_all(ex, [path], tmp_path / "cache", "test")
    for a, b in zip(d1.features, d2.features):
        np.testing.assert_array_equal(a, b)


def _similarity(a, b, rule="best-pair"):
    return float(similarity_matrix([a], [b], rule)[0, 0])


def _describe_file(ex, path):
    return ex.describe(read_image(path), str(path))


# -------------------------------------------------------------------- baselines
def test_baselines_rank_the_same_place_first(tiny):
    places = [scene(s) for s in range(3)]
    queries = [cv2.GaussianBlur(p, (3, 3), 0) for p in places]
    for method in (CLM(tiny, 25, crop_size=32, dim=64), CWI(tiny), DenseSIFT(), GIST()):
        sim = method.similarity_matrix([method.describe(q) for q in queries], [method.describe(p) for p in places])
        assert sim.shape == (3, 3)
        assert (sim.argmax(axis=1) == np.arange(3)).all(), method


def test_clm_shape_weighting():
    f = np.eye(2, dtype=np.float32)
    boxes = np.array([[0, 0, 10, 10], [0, 0, 20, 40]])
    assert clm_similarity(f, boxes, f, boxes) == pytest.approx(1.0)
    stretched = boxes * np.array([1, 1, 2, 1])
    assert clm_similarity(f, boxes, f, stretched) == pytest.approx(np.exp(-0.25))
    assert clm_similarity(f, boxes, f[:0], boxes[:0]) == 0.0


# -------------------------------------------------------------- LDDModel
def _random_descs(n: int, rng: np.random.Generator, dim: int = 16) -> list[LDDescriptor]:
    out = []
    for _ in range(n):
        feats = [rng.normal(size=(3, dim)).astype(np.float32) for _ in range(3)]
        feats = [f / np.linalg.norm(f, axis=1, keepdims=True) for f in feats]
        boxes = [np.array([[10 * s + k, 0, 4, 4] for k in range(3)], np.int32) for s in range(3)]
        out.append(LDDescriptor(feats, boxes, 0.0))
    return out


def test_ldd_model_protocol_and_filter_localises():
    from maps.location_graph import LocationGraph, csr_from_lists
    from observation_models.base import ObservationModel

    rng = np.random.default_rng(0)
    refs = _random_descs(6, rng)
    model = LDDModel({i: refs[i] for i in range(5)}, temperature=0.2, n_states=6)  # state 5 has no image
    assert isinstance(model, ObservationModel)
    ip, ix = csr_from_lists([[i + 1] for i in range(5)] + [[5]])
    g = LocationGraph(np.zeros((6, 2)), np.zeros(6), ip, ix, np.zeros((6, 4), np.uint8))
    obs = model.simulate(2, g, rng)
    ll = model.log_likelihood(obs, g)
    assert ll.shape == (6,) and ll.argmax() == 2 and ll[5] == pytest.approx(-np.log(5))
    assert np.exp(ll[:5]).sum() == pytest.approx(1.0)
    with pytest.raises(DataError, match="no reference image"):
        model.simulate(5, g, rng)
    with pytest.raises(DataError, match="LDDescriptor"):
        model.log_likelihood(np.zeros(4), g)
    hist = pytest.importorskip("mapfilter.histogram")
    hf = hist.HistogramFilter(g, model)
    beliefs = list(hf.run([model.simulate(s, g, rng) for s in (1, 2, 3)]))
    assert beliefs[-1].argmax == 3 and beliefs[-1].probabilities[3] > beliefs[0].probabilities[1] - 1e-9


def test_fit_temperature_recovers_a_sharper_softmax_for_cleaner_data():
    rng = np.random.default_rng(1)
    n = 30
    clean = rng.normal(0, 0.05, (n, n)) + np.eye(n)
    noisy = rng.normal(0, 0.5, (n, n)) + np.eye(n)
    correct = np.eye(n, dtype=bool)
    assert fit_softmax_temperature(clean, correct) < fit_softmax_temperature(noisy, correct)


# ----------------------------------------------------------- evaluation, CLI
def _write_pairs(root: Path, n: int = 4) -> None:
    (root / "query").mkdir(parents=True)
    (root / "ref").mkdir()
    for i in range(n):
        cv2.imwrite(str(root / "ref" / f"{i:07d}.png"), scene(10 + i))
        cv2.imwrite(str(root / "query" / f"{i:07d}.png"), cv2.GaussianBlur(scene(10 + i), (3, 3), 0))


def test_metrics_precision_and_pr_curve():
    from evaluation.ldd.place_recognition import pr_curve, precision_at_full_recall

    sim = np.array([[0.9, 0.1, 0.0], [0.5, 0.45, 0.0], [0.0, 0.2, 0.8]])
    gt = [frozenset([0]), frozenset([1]), frozenset([2])]
    assert precision_at_full_recall(sim, gt) == pytest.approx(2 / 3)
    curve = np.array(pr_curve(sim, gt))
    assert curve[-1].tolist() == pytest.approx([1.0, 2 / 3])
    assert curve[0, 1] == 1.0 and np.all(np.diff(curve[:, 0]) >= 0)


def test_ldd_eval_cli_end_to_end(tmp_path, monkeypatch):
    from evaluation import cli
    from evaluation.ldd import place_recognition as ldd_eval

    real_build = ldd_eval.build_methods
    monkeypatch.setattr(ldd_eval, "build_methods",  # a tiny backbone keeps the run fast
                        lambda names, backbone, *a: real_build(names, "tiny", *a))
    _write_pairs(tmp_path / "ds")
    out = tmp_path / "out" / "r.json"
    rc = cli.main(["ldd-eval", "--dataset", str(tmp_path / "ds"), "--json", str(out), "--plot",
                   str(tmp_path / "out" / "pr.png"), "--methods", "LDD-25", "CLM-25", "SIFT", "GIST",
                   "--filter-plot", str(tmp_path / "out" / "filter.png"), "--filter-frames", "3"])
    assert rc == 0
    rep = json.loads(out.read_text())
    assert rep["dataset"] == "ds" and rep["n_queries"] == 4
    assert set(rep["methods"]) == {"LDD-25", "CLM-25", "SIFT", "GIST"}
    for m in rep["methods"].values():
        assert 0 <= m["precision_at_full_recall"] <= 1 and m["pr_curve"][-1][0] == 1.0
    assert rep["methods"]["SIFT"]["precision_at_full_recall"] == 1.0
    assert len(rep["filter"]["top1"]) == 3
    assert "| LDD-25 |" in (tmp_path / "out" / "r_table.md").read_text()
    for name in ("pr.png", "filter.png", "r_similarity_LDD-25.png", "r_similarity.npz"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    assert list((tmp_path / "out" / "ldd_cache").rglob("*.npz"))


def test_ldd_eval_bad_input(tmp_path, capsys):
    from evaluation import cli

    assert cli.main(["ldd-eval", "--dataset", str(tmp_path / "nope"), "--json", str(tmp_path / "r.json")]) == 2
    assert "nope" in capsys.readouterr().err
    _write_pairs(tmp_path / "ds", 2)
    (tmp_path / "ds" / "query" / "0000001.png").write_bytes(b"broken")
    rc = cli.main(["ldd-eval", "--dataset", str(tmp_path / "ds"), "--json", str(tmp_path / "r.json"),
                   "--methods", "SIFT"])
    assert rc == 2 and "0000001.png" in capsys.readouterr().err
    assert cli.main(["ldd-eval", "--dataset", str(tmp_path / "ds"), "--json", str(tmp_path / "r.json"),
                     "--methods", "NetVLAD"]) == 2


# ------------------------------------------------------------------ real data
@pytest.mark.slow
def test_corridor_subset_ldd_beats_chance():
    from evaluation.ldd.place_recognition import load_pair_dataset

    data = load_pair_dataset(shared_path("vpr", "vprbench_corridor"))
    assert len(data.queries) == 111 and data.ground_truth[0] == frozenset({0, 1, 2})
    ex = LDDExtractor(load_backbone(device="cpu"), LDDConfig())
    idx = list(range(0, 111, 5))  # 23 places keep the check quick
    q = [_describe_file(ex, data.queries[i]) for i in idx]
    r = [_describe_file(ex, data.refs[i]) for i in idx]
    sim = similarity_matrix(q, r)
    top1 = np.mean(sim.argmax(axis=1) == np.arange(len(idx)))
    assert top1 > 0.3  # chance is 1/23


@pytest.mark.slow
def test_gardens_point_full_resolution_triple():
    root = shared_path("vpr", "vprbench_oneimage_gardenspoint")
    ex = LDDExtractor(load_backbone(device="cpu"), LDDConfig(vanishing_point=True))
    q = _describe_file(ex, root / "query" / "0000000.jpg")
    assert q.image_shape == (540, 960) and sum(q.counts) >= 20
    refs = [_describe_file(ex, root / "ref" / f"000000{i}.jpg") for i in (0, 1)]
    assert all(_similarity(q, r) > 0.5 for r in refs)
