"""Audio: sound events synthesised into a trailing 1 s microphone window.

Each sound attribute has its own spectral signature (a pure whistle, a low beat, harmonic barks, a
decaying piano chord, inharmonic metal partials, a high squeak, a duck's honk, paper crackle, key
jangle). All frequencies stay below 3.8 kHz so the default 8 kHz sample rate represents them. Events
are mixed into a buffer that runs ahead of the window, so a long sound spills into later frames.
Between events the window is exact silence.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from lerobot_fuse.sim.objects import SOUND_NAMES

VARIANTS_PER_SOUND = 4
MAX_SOUND_SECONDS = 0.8


def _envelope(n: int, attack: float, decay: float, sample_rate: int) -> np.ndarray:
    t = np.arange(n) / sample_rate
    return np.minimum(1.0, t / max(attack, 1e-4)) * np.exp(-t / decay)


def synthesize(sound: str, sample_rate: int, rng: np.random.Generator) -> np.ndarray:
    """Synthesises one instance of a sound (float32 mono in [-1, 1]); `rng` varies pitch and timing."""
    if sound not in SOUND_NAMES:
        raise ValueError(f"synthesize: 'sound' must be one of {list(SOUND_NAMES)}, found {sound!r}")
    if sample_rate < 8000:
        raise ValueError(f"synthesize: 'sample_rate' must be at least 8000 Hz, found {sample_rate}")
    pitch = float(rng.uniform(0.97, 1.03))
    seconds = 0.6
    n = int(seconds * sample_rate)
    t = np.arange(n) / sample_rate
    if sound == "whistling":  # pure tone with vibrato
        freq = 1800 * pitch + 60 * np.sin(2 * np.pi * 6 * t)
        wave = np.sin(2 * np.pi * np.cumsum(freq) / sample_rate) * _envelope(n, 0.03, 0.5, sample_rate)
    elif sound == "rap":  # low kick drum beat with noisy snare hits
        wave = np.zeros(n)
        for start in (0.0, 0.15, 0.3, 0.45):
            i = int(start * sample_rate)
            m = n - i
            tt = np.arange(m) / sample_rate
            wave[i:] += np.sin(2 * np.pi * (90 * pitch) * tt) * np.exp(-tt / 0.05)
        wave += 0.15 * rng.standard_normal(n) * (np.sin(2 * np.pi * 3.3 * t) > 0.7)
    elif sound == "barking":  # two harmonic barks around 450 Hz
        wave = np.zeros(n)
        for start in (0.0, 0.3):
            i = int(start * sample_rate)
            m = min(n - i, int(0.18 * sample_rate))
            tt = np.arange(m) / sample_rate
            f0 = 450 * pitch * (1 - 0.8 * tt)
            phase = 2 * np.pi * np.cumsum(f0) / sample_rate
            bark = sum(np.sin(k * phase) / k for k in (1, 2, 3, 4))
            wave[i : i + m] += bark * np.sin(np.pi * tt / 0.18)
    elif sound == "piano":  # decaying C-major chord with harmonics
        wave = np.zeros(n)
        for f in (261.6, 329.6, 392.0):
            for k, amp in ((1, 1.0), (2, 0.4), (3, 0.2)):
                wave += amp * np.sin(2 * np.pi * f * pitch * k * t)
        wave *= _envelope(n, 0.005, 0.25, sample_rate)
    elif sound == "metal":  # inharmonic clang, long ring
        wave = sum(
            a * np.sin(2 * np.pi * f * pitch * t) for f, a in ((930, 1.0), (2460, 0.7), (3370, 0.5))
        ) * _envelope(n, 0.002, 0.35, sample_rate)
    elif sound == "squeaking":  # fast upward sweep, high
        freq = (2600 + 900 * ((t * 5) % 1.0)) * pitch
        wave = np.sin(2 * np.pi * np.cumsum(freq) / sample_rate) * _envelope(n, 0.01, 0.4, sample_rate)
    elif sound == "squeaky":  # rubber duck honk: two notes with strong odd harmonics
        f0 = np.where(t < 0.2, 700.0, 950.0) * pitch
        phase = 2 * np.pi * np.cumsum(f0) / sample_rate
        wave = (np.sin(phase) + 0.5 * np.sin(3 * phase)) * _envelope(n, 0.01, 0.3, sample_rate)
    elif sound == "crinkly":  # random high-passed clicks (paper crackle)
        clicks = (rng.random(n) < 0.02) * rng.standard_normal(n)
        wave = np.diff(clicks, prepend=0.0) * _envelope(n, 0.001, 0.3, sample_rate) * 2.0
    elif sound == "jangly":  # bursts of high inharmonic partials (keys)
        wave = np.zeros(n)
        for start in rng.uniform(0, 0.4, 5):
            i = int(start * sample_rate)
            tt = np.arange(n - i) / sample_rate
            partials = sum(np.sin(2 * np.pi * f * pitch * tt) for f in (3050, 3310, 3620))
            wave[i:] += partials * np.exp(-tt / 0.04) / 3
    else:  # pragma: no cover
        raise AssertionError(sound)
    wave = np.asarray(wave, np.float64)
    peak = np.max(np.abs(wave))
    return (0.6 * wave / peak).astype(np.float32) if peak > 0 else wave.astype(np.float32)


@lru_cache(maxsize=8)
def sound_bank(sample_rate: int) -> dict[str, tuple[np.ndarray, ...]]:
    """A few precomputed variants of every sound at `sample_rate` (deterministic, cached)."""
    rng = np.random.default_rng(7)
    return {s: tuple(synthesize(s, sample_rate, rng) for _ in range(VARIANTS_PER_SOUND)) for s in SOUND_NAMES}


class AudioStream:
    """The microphone: a trailing window of `window_seconds` plus a buffer of what is still to come.

    Args:
        sample_rate: Samples per second.
        fps: Control rate; each `advance()` moves time on by `sample_rate / fps` samples.
        window_seconds: Length of the observed trailing window.
    """

    def __init__(self, sample_rate: int, fps: int, window_seconds: float = 1.0) -> None:
        if sample_rate % fps:
            raise ValueError(f"AudioStream: 'sample_rate' ({sample_rate}) must be a multiple of fps ({fps})")
        self.sample_rate = sample_rate
        self.window = int(round(window_seconds * sample_rate))
        self.step = sample_rate // fps
        self._bank = sound_bank(sample_rate)
        self._ahead = int(MAX_SOUND_SECONDS * sample_rate) + self.step
        self._buffer = np.zeros(self.window + self._ahead, np.float32)

    def reset(self) -> None:
        """Back to silence."""
        self._buffer[:] = 0.0

    def advance(self) -> None:
        """Moves time on by one control step."""
        self._buffer[: -self.step] = self._buffer[self.step :]
        self._buffer[-self.step :] = 0.0

    def play(self, sound: str, rng: np.random.Generator, gain: float = 1.0) -> None:
        """Mixes an instance of `sound` in, starting within the control step that just ended."""
        variants = self._bank[sound]
        wave = variants[int(rng.integers(len(variants)))]
        start = self.window - self.step + int(rng.integers(self.step // 2))
        end = min(len(self._buffer), start + len(wave))
        self._buffer[start:end] += gain * wave[: end - start]

    def window_view(self) -> np.ndarray:
        """The trailing window (float32 (N,), clipped to [-1, 1] like a microphone); a copy, safe to keep."""
        return np.clip(self._buffer[: self.window], -1.0, 1.0)


def band_energies(waveform: np.ndarray, sample_rate: int, bands: int = 32) -> np.ndarray:
    """Log energy in `bands` linear frequency bands up to Nyquist: a trivial spectral fingerprint."""
    spectrum = np.abs(np.fft.rfft(np.asarray(waveform, np.float64))) ** 2
    edges = np.linspace(0, len(spectrum), bands + 1).astype(int)
    energies = np.add.reduceat(spectrum, edges[:-1])
    return np.log(energies + 1e-8).astype(np.float32)


def spectrogram(waveform: np.ndarray, frame: int = 256, hop: int = 64) -> np.ndarray:
    """Log-magnitude spectrogram (freq x time, float32, low frequencies first) for display."""
    wave = np.asarray(waveform, np.float32)
    if len(wave) < frame:
        raise ValueError(f"spectrogram: waveform must have at least {frame} samples, found {len(wave)}")
    count = 1 + (len(wave) - frame) // hop
    index = np.arange(frame)[None, :] + hop * np.arange(count)[:, None]
    frames = wave[index] * np.hanning(frame).astype(np.float32)[None, :]
    return np.log1p(np.abs(np.fft.rfft(frames, axis=1)).T * 10.0).astype(np.float32)
