"""Every registered model: contract, gradients, pinned size, registry errors."""

from __future__ import annotations

import pytest
import torch

from brakedist.errors import InputError
from brakedist.models import (
    count_params,
    create_model,
    list_models,
    model_info,
    model_kind,
    model_names,
)

# Parameter counts at each model's default length. A new model must be added here.
PINNED_PARAMS = {
    "linear": 18_865,  # 3 * 6288 + 1
    "resnet1d": 67_041,  # the paper's figure at 6288
    "resnet2d": 148_865,
    "resnet1d_gap": 67_777,
    "specnet": 45_723,
    "physnet": 45_853,
}

#: The networks: the tracker kind fits on metadata and has no gradients (its own tests below).
NAMES = [n for n in model_names() if model_kind(n) == "network"]
TRACKERS = [n for n in model_names() if model_kind(n) == "tracker"]


def _batch(length: int, b: int = 2, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, 3, length, generator=g)


@pytest.mark.parametrize("name", NAMES)
def test_contract_and_gradients(name):
    torch.manual_seed(0)
    info = model_info(name)
    model = create_model(name)
    x = _batch(info.default_length)
    y = model(x)
    assert y.shape == (2,) and y.dtype == torch.float32
    assert torch.isfinite(y).all()
    (y - 10.0).abs().mean().backward()
    for pname, p in model.named_parameters():
        assert p.grad is not None, f"{name}: no gradient for {pname}"
        assert torch.isfinite(p.grad).all(), f"{name}: non-finite gradient for {pname}"


@pytest.mark.parametrize("name", NAMES)
def test_param_count_pinned(name):
    assert name in PINNED_PARAMS, f"pin the parameter count of new model {name!r}"
    assert count_params(create_model(name)) == PINNED_PARAMS[name]
    assert model_info(name).n_params == PINNED_PARAMS[name]


@pytest.mark.parametrize("name", NAMES)
def test_starts_near_init_bias(name):
    # Every model's last layer starts at init_bias, so training starts near the mean predictor.
    torch.manual_seed(0)
    model = create_model(name, init_bias=20.0).eval()
    with torch.no_grad():
        y = model(_batch(model_info(name).default_length))
    assert (y - 20.0).abs().max() < 3.0


@pytest.mark.parametrize("name", [n for n in NAMES if model_info(n).length_agnostic])
def test_length_agnostic_two_lengths(name):
    model = create_model(name).eval()
    with torch.no_grad():
        for length in (2048, 9001):
            y = model(_batch(length))
            assert y.shape == (2,) and torch.isfinite(y).all()


def test_paper_resnet1d_figures():
    info = model_info("resnet1d")
    assert info.n_params == 67_041
    assert abs(info.macs - 69.6e6) / 69.6e6 < 0.01
    assert info.default_length == 6288 and not info.length_agnostic


def test_list_models_fields():
    infos = {i.name: i for i in list_models()}
    assert set(NAMES) >= {"linear", "resnet1d", "resnet2d", "specnet", "physnet"}
    assert set(infos) == set(NAMES) | set(TRACKERS)
    assert set(TRACKERS) == {"ordertrack", "ordertrack+context", "ordertrack+speed"}
    assert infos["resnet2d"].input_form == "2d" and infos["resnet2d"].default_length == 10_000
    for name in TRACKERS:  # served torch-free; their size depends on the fit
        i = infos[name]
        assert i.kind == "tracker" and i.torch_free and i.n_params is None and i.description
        assert {"groups", "surface", "speed_mph"} <= set(i.needs)
    assert "measured_speed_mph" in infos["ordertrack+speed"].needs
    assert "measured_speed_mph" not in infos["ordertrack"].needs
    for i in (infos[n] for n in NAMES):
        assert i.kind == "network" and not i.torch_free and not i.needs
        assert i.macs > 0 and i.description
        if i.name not in ("linear", "resnet1d", "resnet2d"):
            assert i.n_params < 200_000 and i.length_agnostic


def test_registry_errors():
    with pytest.raises(InputError, match="known models: .*ordertrack.*resnet1d"):
        create_model("no_such_model")
    with pytest.raises(InputError, match="at least 512"):
        create_model("ordertrack", length=100)
    # The tracker's shortest window is a duration (20 ms): 10 samples at 500 Hz, so the
    # paper's 0.25 s at 500 Hz (126 samples) builds and 9 samples do not.
    create_model("ordertrack", length=126, sample_rate=500.0)
    with pytest.raises(InputError, match="at least 11 at 500 Hz"):
        create_model("ordertrack", length=9, sample_rate=500.0)
    with pytest.raises(InputError, match="10000"):
        create_model("resnet2d", length=6288)
    with pytest.raises(InputError):
        model_info("nope")


def test_resnet2d_reshapes_row_by_row():
    # The 2D model must see sample i*100 + j at row i, column j: a 1x1 conv stack is
    # spatially local, so perturbing sample 150 changes only outputs near (1, 50).
    model = create_model("resnet2d").eval()
    feats = model.features[0]  # the first 1x1 conv
    x = torch.zeros(1, 3, 10_000)
    x[0, 0, 150] = 1.0
    img = feats(x.reshape(1, 3, 100, 100)) - feats(torch.zeros(1, 3, 100, 100))
    nz = img.abs().sum(1)[0].nonzero().tolist()
    assert nz == [[1, 50]]


def test_physnet_components_bounded():
    model = create_model("physnet", init_bias=20.0).eval()
    with torch.no_grad():
        c = model.components(_batch(6288, b=3))
        d = model(_batch(6288, b=3))
    assert (c["v"] > 0).all() and (c["t"] >= 0).all()
    assert (c["mu"] >= 0.5).all() and (c["mu"] <= 1.0).all()
    d_ft = (c["v"] * c["t"] + c["v"] ** 2 / (2 * c["a"])) / 0.3048
    assert torch.allclose(d, d_ft, rtol=1e-5)
    assert 7.6 < float(c["v"].mean()) < 8.6  # 20 ft at mu 0.75 and t 0.2 s: 8.1 m/s


def test_specnet_resolves_frequency():
    # The fixed front end must separate tones 1 % apart (~0.5 ft at 25 mph).
    from brakedist.models.ours import LogSpectrum

    spec = LogSpectrum()
    t = torch.arange(6288) / 25_000.0
    peaks = []
    for f in (600.0, 606.0, 612.0):
        x = torch.sin(2 * torch.pi * f * t).expand(1, 3, -1)
        peaks.append(int(spec(x)[0, 0].argmax()))
    assert peaks[0] < peaks[1] < peaks[2]


@pytest.mark.parametrize("name", NAMES)
def test_every_factory_takes_length_and_sample_rate(name):
    # One call shape for every model: no caller inspects a factory's signature.
    from brakedist.models.registry import _entry, default_length

    e = _entry(name)
    model = e.factory(default_length(name), 12_500.0)
    assert isinstance(model, torch.nn.Module)


@pytest.mark.parametrize("name", ["specnet", "physnet"])
def test_spectral_models_place_their_bins_by_the_sample_rate(name):
    a = create_model(name, sample_rate=25_000.0).trunk.spectrum
    b = create_model(name, sample_rate=12_500.0).trunk.spectrum
    assert (a.sample_rate, b.sample_rate) == (25_000.0, 12_500.0)
    # At half the rate a bin (sample_rate / n_fft) is half as wide, so the same 0-1.2 kHz
    # band holds twice as many.
    assert abs(b.n_bins - 2 * a.n_bins) <= 2
