"""CNN junction/gap classifiers: data layout, training with early stopping, calibration, CLI, soft BSD model."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from maps.errors import DataError
from maps.location_graph import LocationGraph, csr_from_lists
from observation_models.images.bsd_cnn import (
    augment,
    classification_metrics,
    fit_logit_temperature,
    load_bsd_dataset,
    load_bsd_model,
    train_bsd,
)
from observation_models.soft_bsd import SoftBSDModel


def view(kind: str, positive: bool, rng: np.random.Generator, size: int = 48) -> np.ndarray:
    """Drawn views: a junction is a bright horizontal road band; a gap is a bright vertical strip."""
    img = rng.integers(40, 90, (size, size, 3)).astype(np.uint8)
    if positive:
        if kind == "junction":
            y = int(rng.integers(size // 3, size // 2))
            img[y:y + size // 6] = 230
        else:
            x = int(rng.integers(size // 4, size // 2))
            img[:, x:x + size // 6] = 230
    return img


def write_folders(root: Path, n: int = 10, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for folder, kind, pos in (("junctions", "junction", True), ("non_junctions", "junction", False),
                              ("gaps", "gap", True), ("non_gaps", "gap", False)):
        (root / folder).mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(root / folder / f"{i:03d}.png"), view(kind, pos, rng))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from observation_models.images.backbones import load_backbone

    root = tmp_path_factory.mktemp("bsd")
    write_folders(root / "data", n=8)
    out = root / "model.pt"
    res = train_bsd(load_bsd_dataset(root / "data"), out, load_backbone("tiny", device="cpu", input_size=32),
                    epochs=12, batch_size=8, lr=5e-3, patience=4, fine_tune=99, seed=0, progress=False)
    return root, out, res


def test_dataset_layouts(tmp_path):
    write_folders(tmp_path, n=2)
    s = load_bsd_dataset(tmp_path)
    assert len(s) == 8 and sorted({(x.task, x.label) for x in s}) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    (tmp_path / "images").mkdir()
    rng = np.random.default_rng(0)
    cv2.imwrite(str(tmp_path / "images" / "loc7_front.png"), view("junction", True, rng))
    cv2.imwrite(str(tmp_path / "images" / "loc7_left.png"), view("gap", False, rng))
    with open(tmp_path / "labels.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([["location_id", "view", "label"], ["loc7", "front", 1], ["loc7", "left", 0]])
    s = load_bsd_dataset(tmp_path)
    extra = [x for x in s if x.location == "loc7"]
    assert [(x.view, x.task, x.label) for x in extra] == [("front", 0, 1), ("left", 1, 0)]


def test_dataset_bad_input(tmp_path):
    with pytest.raises(DataError, match="not found"):
        load_bsd_dataset(tmp_path / "none")
    with pytest.raises(DataError, match="no training images"):
        load_bsd_dataset(tmp_path)
    (tmp_path / "labels.csv").write_text("location_id,view,label\nx,up,1\n")
    with pytest.raises(DataError, match="labels.csv:2.*view"):
        load_bsd_dataset(tmp_path)
    (tmp_path / "labels.csv").write_text("location_id,view,label\nx,front,1\n")
    with pytest.raises(DataError, match="x_front"):
        load_bsd_dataset(tmp_path)


def test_training_learns_both_classifiers(trained):
    root, out, res = trained
    assert out.is_file()
    for task in ("junction", "gap"):
        m = res.metrics[task]
        assert m["n"] >= 4 and m["accuracy"] >= 0.75, res.metrics
    assert 0 <= res.best_epoch < len(res.history) <= 12
    # reloaded checkpoint gives the same calibrated probabilities
    model = load_bsd_model(out, "cpu")
    rng = np.random.default_rng(5)
    imgs = [view("junction", True, rng), view("junction", False, rng)]
    np.testing.assert_allclose(model.predict_proba(imgs), res.model.predict_proba(imgs), atol=1e-5)
    assert torch.all(model.temperature > 0)


def test_early_stopping_stops_before_the_epoch_limit(tmp_path):
    from observation_models.images.backbones import load_backbone

    write_folders(tmp_path / "d", n=4)
    res = train_bsd(load_bsd_dataset(tmp_path / "d"), tmp_path / "m.pt",
                    load_backbone("tiny", device="cpu", input_size=32), epochs=40, lr=0.0, patience=2, progress=False)
    assert len(res.history) == 3  # lr 0: the validation loss never improves after epoch 1


def test_cli_train_and_predict(trained, tmp_path):
    from evaluation import cli

    _, out, _ = trained
    rng = np.random.default_rng(9)
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    truth = {"a": (1, 0, 0, 1), "b": (0, 1, 1, 0)}
    for loc, bits in truth.items():
        for k, v in enumerate(("front", "right", "back", "left")):
            kind = "junction" if v in ("front", "back") else "gap"
            cv2.imwrite(str(imgs / f"{loc}_{v}.png"), view(kind, bool(bits[k]), rng))
    (imgs / "c_front.png").write_bytes(cv2.imencode(".png", view("junction", True, rng))[1].tobytes())
    csv_path = tmp_path / "bits.csv"
    assert cli.main(["predict-bsd", "--model", str(out), "--images", str(imgs), "--out", str(csv_path)]) == 0
    with open(csv_path, newline="") as fh:
        rows = {r["location_id"]: r for r in csv.DictReader(fh)}
    assert set(rows) == {"a", "b", "c"}
    for loc, bits in truth.items():
        got = tuple(int(rows[loc][n]) for n in ("front_junction", "right_gap", "back_junction", "left_gap"))
        assert sum(g == b for g, b in zip(got, bits)) >= 3, (loc, got)
    assert rows["c"]["right_gap"] == "-1" and rows["c"]["p_right_gap"] == ""
    data = tmp_path / "train"
    write_folders(data, n=3)
    model2 = tmp_path / "m2.pt"
    assert cli.main(["train-bsd", "--data", str(data), "--out", str(model2), "--backbone", "tiny",
                     "--input-size", "32", "--epochs", "2", "--json", str(tmp_path / "m2.json")]) == 0
    assert model2.is_file() and (tmp_path / "m2.json").is_file()


def test_cli_bad_input(tmp_path, capsys):
    from evaluation import cli

    bogus = tmp_path / "bogus.pt"
    torch.save({"hello": 1}, bogus)
    assert cli.main(["predict-bsd", "--model", str(bogus), "--images", str(tmp_path), "--out", "x.csv"]) == 2
    assert "bogus.pt" in capsys.readouterr().err
    assert cli.main(["train-bsd", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "m.pt")]) == 2


def test_calibration_and_metrics():
    rng = np.random.default_rng(0)
    y = rng.integers(0, 2, 2000)
    true_logit = np.where(y == 1, 1.0, -1.0) + rng.normal(0, 1.0, 2000)
    # x = ±1 + N(0, 1): the calibrated logit is 2x
    assert 2.0 < fit_logit_temperature(5 * true_logit, y) < 3.2  # Bayes log-odds are 2x, so T = 5 / 2
    m = classification_metrics(np.array([0.9, 0.2, 0.7, 0.4]), np.array([1, 1, 0, 0]))
    assert (m["tpr"], m["tnr"], m["accuracy"]) == (0.5, 0.5, 0.5)


def test_augment_keeps_shape_range():
    rng = np.random.default_rng(0)
    img = view("gap", True, rng)
    out = augment(img, rng)
    assert out.dtype == np.uint8 and out.ndim == 3 and 0.8 * 48 - 1 <= out.shape[0] <= 48


def test_soft_bsd_model():
    bits = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [1, 1, 1, 1]])
    ip, ix = csr_from_lists([[1], [2], [0]])
    g = LocationGraph(np.zeros((3, 2)), np.zeros(3), ip, ix, bits)
    m = SoftBSDModel(eps=0.01)
    ll = m.log_likelihood(np.array([0.9, 0.2, 0.1, 0.1]), g)
    assert ll.argmax() == 0
    expected = np.log(0.9) + np.log(0.8) + np.log(0.9) + np.log(0.9)
    assert ll[0] == pytest.approx(expected)
    # an unsure bit (p = 0.5) or a missing view (NaN) does not change the ranking
    ll_nan = m.log_likelihood(np.array([0.9, np.nan, 0.1, 0.1]), g)
    assert ll_nan.argmax() == 0 and np.isfinite(ll_nan).all()
    rng = np.random.default_rng(0)
    sims = np.array([m.simulate(2, g, rng) for _ in range(200)])
    assert sims.min() >= 0 and sims.max() <= 1 and (sims > 0.5).mean() > 0.8
    with pytest.raises(DataError, match="4 probabilities"):
        m.log_likelihood(np.array([0.5, 0.5]), g)
    with pytest.raises(DataError, match=r"\[0, 1\]"):
        m.log_likelihood(np.array([1.5, 0, 0, 0]), g)
    from observation_models.base import ObservationModel

    assert isinstance(m, ObservationModel)
