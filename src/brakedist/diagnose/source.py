"""Where ``diagnose`` reads its samples from: a recording, block by block.

A WAV file is streamed (``soundfile.blocks``), so a recording of any length is read in
bounded memory, and it may be what a microphone or a logger writes: any number of channels,
integer PCM or float (the comb search needs no physical scale, so the integer samples that
``brakedist import`` refuses are read here as fractions of full scale). Every other format
(a session CSV, MDF4, TDMS) is read whole by the reader ``brakedist import`` uses
(:func:`brakedist.data.session.read_session`, under its size limits) and then served in
blocks the same way.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from brakedist.data.layout import CHANNELS
from brakedist.data.session import read_session
from brakedist.errors import InputError, excerpt

#: Bytes of float64 samples read at a time, every channel of the file together: a block's
#: frames are this over the channel count, so 256 channels read as few frames as one
#: channel reads many.
BLOCK_BYTES = 4 << 20


def block_frames(channels: int) -> int:
    """Frames a block holds for a file of ``channels`` channels (:data:`BLOCK_BYTES`).

    Args:
        channels: channels in the file (soundfile reads all of them).
    """
    return max(1, BLOCK_BYTES // (8 * max(1, channels)))


@dataclass
class Source:
    """A recording opened for reading.

    Attributes:
        name: how to name it in messages.
        fs: sample rate, Hz.
        n_frames: samples per channel.
        channels: the channels' names.
        full_scale: the magnitude at which the samples clip where the format fixes one
            (1.0 for PCM WAV, as soundfile scales it), else None.
    """

    name: str
    fs: float
    n_frames: int
    channels: list[str]
    full_scale: float | None = None
    _path: Path | None = None
    _array: np.ndarray | None = field(default=None, repr=False)

    def blocks(self, cols: list[int]) -> Iterator[np.ndarray]:
        """The selected channels, ``(m, len(cols))`` float64 blocks in time order.

        Args:
            cols: indices into ``channels``.
        """
        frames = block_frames(len(self.channels))
        if self._array is not None:
            for a in range(0, self.n_frames, frames):
                yield np.asarray(self._array[a : a + frames, cols], dtype=np.float64)
            return
        sf = _soundfile()
        for b in sf.blocks(str(self._path), blocksize=frames, dtype="float64", always_2d=True):
            yield b[:, cols]


def _soundfile():
    try:
        return importlib.import_module("soundfile")
    except ImportError:
        raise InputError(
            "reading WAV files needs the 'soundfile' package: pip install 'brakedist[formats]'"
        ) from None


def from_array(x: np.ndarray, fs: float, name: str = "signal") -> Source:
    """An in-memory signal as a source (tests, the evidence script).

    Args:
        x: ``(n,)`` or ``(n, C)`` samples; three columns are named ax_g, ay_g, az_g.
        fs: sample rate, Hz.
        name: its name in messages.
    """
    x = np.asarray(x)
    x = x[:, None] if x.ndim == 1 else x
    names = list(CHANNELS) if x.shape[1] == 3 else [f"ch{j}" for j in range(x.shape[1])]
    return Source(name, float(fs), int(x.shape[0]), names, None, None, x)


def open_source(path: str | Path) -> Source:
    """Open a recording by its suffix: a WAV streamed, anything else read whole.

    Args:
        path: the file.

    Raises:
        InputError: unreadable, empty, or (for the other formats) what their reader refuses.
    """
    path = Path(path)
    name = str(path)
    if not path.is_file():
        raise InputError("no such file", name)
    if path.suffix.lower() != ".wav":
        sig, fs = read_session(path, name)
        return from_array(sig, fs, name)
    sf = _soundfile()
    try:
        info = sf.info(str(path))
    except Exception as err:  # noqa: BLE001 - any parse failure means "not a WAV file"
        raise InputError(f"not a readable .wav recording ({type(err).__name__})", name) from None
    if info.frames < 1:
        raise InputError("the WAV holds no samples (zero length)", name)
    if not info.samplerate > 0:
        raise InputError("unknown sample rate: the WAV header says 0 Hz", name)
    float_data = info.subtype in ("FLOAT", "DOUBLE")
    if float_data and info.channels == 3:
        names = list(CHANNELS)  # the import contract: three float channels in g, in axis order
    else:
        names = [f"ch{j}" for j in range(info.channels)]
    return Source(
        name, float(info.samplerate), int(info.frames), names, None if float_data else 1.0, path
    )


def select_channels(src: Source, channel: str | None) -> list[int]:
    """The channel indices ``--channel`` names: all where it is None.

    Args:
        src: the opened recording.
        channel: a channel name (``az_g``, ``ch0``), an axis (``x``, ``y``, ``z``), or a
            0-based index; None: every channel (their power spectra are summed).

    Raises:
        InputError: no such channel.
    """
    if channel is None:
        return list(range(len(src.channels)))
    c = channel.strip().lower()
    lower = [n.lower() for n in src.channels]
    axes = {"x": "ax_g", "y": "ay_g", "z": "az_g", "ax": "ax_g", "ay": "ay_g", "az": "az_g"}
    if c in lower:
        return [lower.index(c)]
    if axes.get(c) in lower:
        return [lower.index(axes[c])]
    if c.isdigit() and int(c) < len(src.channels):
        return [int(c)]
    raise InputError(
        f"no channel {excerpt(channel)}: the recording has {', '.join(src.channels)} "
        f"(or give a 0-based index below {len(src.channels)})",
        src.name,
    )
