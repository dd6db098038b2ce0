"""Our own models, aimed at the honest session-held-out protocol.

The training set is small (about 34 sessions of one car, two surfaces, three speed
classes) and a session's windows are near-duplicates, so the models are small (< 200 k
parameters), length-agnostic, and built around what carries the label:

- speed lives in spectral lines whose *frequency* scales with speed (tread-pitch tone
  ~200-400 Hz, concrete tining tone v / 12.7 mm ~530-880 Hz, engine firing rpm / 30
  ~40-60 Hz); a 1 % speed error is ~0.5 ft at 25 mph, so frequency resolution matters;
- surface lives in texture, tone and joint content;
- distance ~ v * t_lag + v^2 / (2 mu g).

Models:

- ``specnet``: fixed log-power spectrum (Hann frames, zero-padded FFT, averaged over frames;
  registered with 4096-sample frames and 0-1.2 kHz, see ``SPECTRUM_DEFAULTS``) -> small 1D
  CNN over frequency with a frequency-coordinate channel -> MLP.
- ``resnet1d_gap``: the paper's residual blocks after a strided stem, global average
  pooling over time, dropout, Linear.
- ``physnet``: the ``specnet`` trunk with a physics-shaped head predicting speed,
  friction-bounded deceleration and lag, combined as v t + v^2 / (2 a).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from brakedist.data.layout import PAPER_LENGTH, PAPER_SAMPLE_RATE
from brakedist.models.registry import register
from brakedist.models.resnet import ResidualBlock
from brakedist.units import FT, G

FT_PER_M = 1.0 / FT


class LogSpectrum(nn.Module):
    """Fixed (non-learned) log-power spectrum of each channel, averaged over frames.

    Frames of ``win_length`` samples (hop ``hop``) are Hann-windowed and zero-padded to
    ``n_fft``; zero-padding does not add resolution (that is ``sample_rate / win_length``,
    12.2 Hz at 2048 samples) but samples the peak finely (6.1 Hz bins at 4096), which lets
    the CNN place a line to a fraction of a bin. The number of output bins depends only on
    ``n_fft``, ``sample_rate`` and ``f_max``, never on the window length, so the same
    weights serve any length. A window shorter than ``win_length`` is analysed as one frame
    of its full length (coarser resolution, same output shape).

    Args:
        sample_rate: samples per second of the input.
        win_length: frame length in samples.
        n_fft: FFT size (>= win_length).
        hop: frame hop in samples.
        f_max: highest frequency kept, Hz.
        eps: floor added to the power before the log.
        f_min: lowest frequency kept, Hz (0 keeps DC).
    """

    def __init__(
        self,
        sample_rate: float = PAPER_SAMPLE_RATE,
        win_length: int = 2048,
        n_fft: int = 4096,
        hop: int = 512,
        f_max: float = 2000.0,
        eps: float = 1e-6,
        f_min: float = 0.0,
    ):
        super().__init__()
        if n_fft < win_length:
            raise ValueError("n_fft must be >= win_length")
        self.sample_rate, self.win_length, self.n_fft, self.hop = (
            float(sample_rate),
            int(win_length),
            int(n_fft),
            int(hop),
        )
        self.eps = float(eps)
        self.first_bin = int(math.ceil(f_min * n_fft / sample_rate))
        last = min(int(f_max * n_fft / sample_rate) + 1, n_fft // 2 + 1)
        self.n_bins = last - self.first_bin
        bins = torch.arange(self.first_bin, last)
        self.register_buffer("freqs", bins * (sample_rate / n_fft), False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (B, C, L) -> (B, C, n_bins) log power.
        win = min(self.win_length, x.shape[-1])
        frames = x.unfold(-1, win, self.hop)  # (B, C, T, win)
        window = torch.hann_window(win, periodic=False, dtype=x.dtype, device=x.device)
        # Remove each frame's mean so the DC bin does not leak into the low bins.
        frames = (frames - frames.mean(-1, keepdim=True)) * window
        band = slice(self.first_bin, self.first_bin + self.n_bins)
        spec = torch.fft.rfft(frames, n=self.n_fft)[..., band]  # (B, C, T, n_bins)
        # Power normalised by window energy, so the level does not depend on win.
        power = spec.real.square() + spec.imag.square()
        power = power.mean(-2) / window.square().sum()  # (B, C, n_bins)
        return torch.log(power + self.eps)


class SpecTrunk(nn.Module):
    """Log spectrum -> small 1D CNN over frequency -> feature vector.

    A frequency-coordinate channel (linear in Hz, -1..1) is appended before the CNN so that
    pooled features still know *where* a line sits, which is the speed cue.

    Args:
        sample_rate: samples per second.
        f_max: highest frequency analysed, Hz.
        f_min: lowest frequency analysed, Hz.
        win_length: spectrum frame length, samples.
        n_fft: FFT size.
        width: channels of the first conv; later layers use 1.5x and 2x.
        n_features: size of the output feature vector.
        dropout: dropout before the feature MLP.
    """

    def __init__(
        self,
        sample_rate: float = PAPER_SAMPLE_RATE,
        f_max: float = 2000.0,
        win_length: int = 2048,
        n_fft: int = 4096,
        width: int = 24,
        n_features: int = 64,
        dropout: float = 0.3,
        f_min: float = 0.0,
    ):
        super().__init__()
        self.spectrum = LogSpectrum(
            sample_rate, win_length, n_fft, hop=win_length // 4, f_max=f_max, f_min=f_min
        )
        nb = self.spectrum.n_bins  # 328 at the class defaults, 394 as registered
        self.register_buffer("coord", torch.linspace(-1.0, 1.0, nb).view(1, 1, nb), False)
        self.in_norm = nn.BatchNorm1d(3)  # standardise each axis' log power
        w1, w2, w3 = width, (3 * width) // 2, 2 * width

        def block(cin: int, cout: int, k: int) -> nn.Sequential:
            return nn.Sequential(
                nn.Conv1d(cin, cout, k, padding=k // 2), nn.BatchNorm1d(cout), nn.ReLU()
            )

        # Bins: nb -> nb/2 -> nb/4 -> nb/8 (328 -> 164 -> 82 -> 41).
        self.cnn = nn.Sequential(
            block(4, w1, 7),
            nn.MaxPool1d(2),
            block(w1, w2, 5),
            nn.MaxPool1d(2),
            block(w2, w3, 5),
            nn.MaxPool1d(2),
            block(w3, w3, 3),
        )
        self.n_pos = 8  # frequency positions kept after the final average pool
        self.mlp = nn.Sequential(
            nn.Flatten(), nn.Dropout(dropout), nn.Linear(w3 * self.n_pos, n_features), nn.ReLU()
        )
        self.n_features = n_features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.in_norm(self.spectrum(x))  # (B, 3, nb)
        s = torch.cat([s, self.coord.expand(s.shape[0], 1, -1)], dim=1)  # (B, 4, nb)
        h = self.cnn(s)  # (B, 2w, nb // 8)
        # Fixed-size average pool to n_pos positions (plain reshape-mean, deterministic on
        # CUDA unlike adaptive pooling's backward); the tail bins that do not fill a group
        # are dropped (1 of 41 at the defaults).
        group = h.shape[-1] // self.n_pos
        h = h[..., : group * self.n_pos].reshape(h.shape[0], h.shape[1], self.n_pos, group)
        return self.mlp(h.mean(-1))  # (B, n_features)


class SpecNet(nn.Module):
    """``specnet``: SpecTrunk -> Linear -> distance (ft).

    Args:
        sample_rate: samples per second of the input.
        init_bias: initial output bias, ft (the training-label mean).
        **trunk_kw: passed to ``SpecTrunk`` (f_max, win_length, n_fft, width, ...).
    """

    def __init__(self, sample_rate: float = PAPER_SAMPLE_RATE, init_bias: float = 0.0, **trunk_kw):
        super().__init__()
        self.trunk = SpecTrunk(sample_rate=sample_rate, **trunk_kw)
        self.fc = nn.Linear(self.trunk.n_features, 1)
        nn.init.constant_(self.fc.bias, float(init_bias))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.trunk(x)).squeeze(1)  # (B,)


class ResNet1dGAP(nn.Module):
    """``resnet1d_gap``: strided stem, the paper's two residual blocks, global average pool.

    Layout: Conv k15 s4 3->c + BN + ReLU; residual block (c, k15/k7); max-pool k3 s2;
    Conv 1x1 c->2c; residual block (2c, k7/k3); max-pool k3 s2; mean over time; dropout;
    Linear 2c -> 1. Pooling over time (the signal is stationary over a window) makes it
    length-agnostic and removes the paper's 50 k-weight flatten head, its main overfitting
    risk.

    Args:
        width: channels of the first block (second block has 2x).
        stride: stride of the stem conv.
        dropout: dropout before the last layer.
        init_bias: initial output bias, ft.
    """

    def __init__(
        self, width: int = 32, stride: int = 4, dropout: float = 0.3, init_bias: float = 0.0
    ):
        super().__init__()
        c = width
        self.features = nn.Sequential(
            nn.Conv1d(3, c, 15, stride=stride, padding=7),
            nn.BatchNorm1d(c),
            nn.ReLU(),
            ResidualBlock(c, 15, 7, dim=1),
            nn.MaxPool1d(3, 2),
            nn.Conv1d(c, 2 * c, 1),
            ResidualBlock(2 * c, 7, 3, dim=1),
            nn.MaxPool1d(3, 2),
        )
        self.drop = nn.Dropout(dropout)
        self.fc = nn.Linear(2 * c, 1)
        nn.init.constant_(self.fc.bias, float(init_bias))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.features(x).mean(-1)  # (B, 2c, L') -> (B, 2c)
        return self.fc(self.drop(h)).squeeze(1)


def _softplus_inv(y: float) -> float:
    # inverse of softplus for y > 0: log(exp(y) - 1), stable for large y
    return y + math.log(-math.expm1(-y))


class PhysNet(nn.Module):
    """``physnet``: SpecTrunk with a physics-shaped head.

    The head predicts speed ``v = softplus(z_v)`` (m/s), friction
    ``mu = mu_min + (mu_max - mu_min) sigmoid(z_mu)``, deceleration ``a = mu g`` (m/s^2) and
    lag ``t = t_scale softplus(z_t)`` (s), and outputs ``d = (v t + v^2 / (2 a)) / 0.3048`` ft.
    The biases start at mu = midpoint, t = 0.2 s and the speed that gives ``init_bias`` ft,
    and the head's weights start small, so the model starts near the mean predictor.

    Args:
        sample_rate: samples per second of the input.
        init_bias: initial output distance, ft (the training-label mean).
        mu_min: lower friction bound.
        mu_max: upper friction bound.
        t_scale: lag scale, s.
        **trunk_kw: passed to ``SpecTrunk``.
    """

    def __init__(
        self,
        sample_rate: float = PAPER_SAMPLE_RATE,
        init_bias: float = 0.0,
        mu_min: float = 0.5,
        mu_max: float = 1.0,
        t_scale: float = 0.1,
        **trunk_kw,
    ):
        super().__init__()
        self.mu_min, self.mu_max, self.t_scale = float(mu_min), float(mu_max), float(t_scale)
        self.trunk = SpecTrunk(sample_rate=sample_rate, **trunk_kw)
        self.head = nn.Linear(self.trunk.n_features, 3)  # z_v, z_mu, z_t
        with torch.no_grad():
            self.head.weight.mul_(0.1)
            t0 = 0.2
            a0 = 0.5 * (self.mu_min + self.mu_max) * G
            d0 = max(float(init_bias), 0.5) / FT_PER_M  # m; floor keeps v0 > 0
            v0 = -a0 * t0 + math.sqrt((a0 * t0) ** 2 + 2 * a0 * d0)  # v t + v^2/2a = d
            self.head.bias.copy_(
                torch.tensor([_softplus_inv(v0), 0.0, _softplus_inv(t0 / self.t_scale)])
            )

    def components(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Speed (m/s), friction, deceleration (m/s^2) and lag (s), each ``(B,)``.

        Args:
            x: ``(B, 3, L)`` normalised windows.

        Returns:
            Dict with keys ``v``, ``mu``, ``a``, ``t``.
        """
        z = self.head(self.trunk(x))  # (B, 3)
        v = F.softplus(z[:, 0])
        mu = self.mu_min + (self.mu_max - self.mu_min) * torch.sigmoid(z[:, 1])
        t = self.t_scale * F.softplus(z[:, 2])
        return {"v": v, "mu": mu, "a": mu * G, "t": t}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = self.components(x)
        d_m = c["v"] * c["t"] + c["v"].square() / (2.0 * c["a"])
        return d_m * FT_PER_M  # (B,)


# Chosen by measurement on the default simulated set, session protocol, 5 folds (MAE ft):
# frames of 2048 / f_max 2 kHz gave specnet 1.87 and physnet 1.84; frames of 4096 (6.1 Hz
# resolution, 3 Hz bins) gave 1.66 / 1.82; with f_max 1.2 kHz (tread, tining and engine
# orders; nothing above carries speed) 1.61 / 1.78. One 6288-sample frame (no averaging
# over frames) was worse (1.99); a narrower net, more epochs or f_min 150 Hz no better.
SPECTRUM_DEFAULTS = {"win_length": 4096, "n_fft": 8192, "f_max": 1200.0}


@register(
    "specnet",
    default_length=PAPER_LENGTH,
    description="ours: fixed log spectrum 0-1.2 kHz -> 1D CNN over frequency -> MLP",
    length_agnostic=True,
)
def _specnet(length: int, sample_rate: float, init_bias: float = 0.0, **kw):
    return SpecNet(sample_rate=sample_rate, init_bias=init_bias, **{**SPECTRUM_DEFAULTS, **kw})


@register(
    "resnet1d_gap",
    default_length=PAPER_LENGTH,
    description="ours: strided stem + paper residual blocks, global average pool, dropout",
    length_agnostic=True,
)
def _resnet1d_gap(length: int, sample_rate: float, init_bias: float = 0.0, **kw):
    # Length and rate unused: global pooling takes any length; the stem sees samples.
    return ResNet1dGAP(init_bias=init_bias, **kw)


@register(
    "physnet",
    default_length=PAPER_LENGTH,
    description="ours: spectral trunk, head v t + v^2/(2 mu g) with bounded mu",
    length_agnostic=True,
)
def _physnet(length: int, sample_rate: float, init_bias: float = 0.0, **kw):
    return PhysNet(sample_rate=sample_rate, init_bias=init_bias, **{**SPECTRUM_DEFAULTS, **kw})
