"""Harmonic spectrum and total harmonic distortion of a sampled waveform.

The analysis follows IEC 61000-4-7: a rectangular window over an integer number of cycles of
the fundamental (synchronised sampling), so that the fundamental and its harmonics fall on
DFT bins and do not leak. With ``cycles`` fundamental cycles in the window the bin spacing is
``fundamental_hz / cycles`` and harmonic h is bin ``h * cycles``; the bins in between are
interharmonics (IEC 61000-4-7 uses 10 cycles at 50 Hz and 12 at 60 Hz, a 200 ms window).

`thd` reports three figures, all normalised by the amplitude ``V_1`` of the fundamental:

``thd``
    IEC 61000-4-7 / IEEE 519 total harmonic distortion of the harmonic *components*:
    ``sqrt(sum_{h=2}^{H} V_h^2) / V_1`` with ``H = max_harmonic`` (50 by default, i.e. 3 kHz at
    60 Hz). Interharmonic bins are not counted (this is not the grouped THDG of the standard).
    Switching ripple at tens of kHz lies far above the 50th harmonic and does not enter it.
``thd_switching``
    Distortion in the bands around the multiples of the switching frequency:
    ``sqrt(sum of V_f^2 over all bins f with |f - j f_sw| < B for some j >= 1) / V_1``,
    harmonic and interharmonic bins alike, up to the Nyquist frequency; ``B`` is
    `sideband_halfwidth_hz` (``f_sw / 2`` by default, so the bands tile everything from
    ``f_sw / 2`` up). `ThdResult.switching_bands` gives each band ``j`` separately.
``thd_total``
    All distortion above the fundamental: ``sqrt(sum of V_f^2 over all bins with
    f_1 < f <= total_limit_hz) / V_1`` (harmonics, interharmonics and switching sidebands; the
    Nyquist frequency by default). A "TDD-like" figure, except that IEEE 519's TDD divides by the
    maximum demand current, not by ``V_1``. DC and bins below the fundamental are excluded.

All amplitudes are peak values of the one-sided spectrum (the ratios are the same for RMS).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

__all__ = ["HarmonicSpectrum", "ThdResult", "harmonic_spectrum", "thd"]

# Window lengths within this many samples of an integer count as synchronised.
_SYNC_TOLERANCE = 1e-6
# A fundamental below this fraction of the largest bin is rounding noise, not a component.
_NOISE_FLOOR = 1e-10


def _positive(name: str, value: object) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not math.isfinite(value)
        or value <= 0.0
    ):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def _readonly(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class HarmonicSpectrum:
    """One-sided amplitude spectrum of a window of whole fundamental cycles.

    Attributes
    ----------
    frequencies_hz : ndarray
        Bin frequencies ``k * fundamental_hz / cycles``, k = 0 .. n_window // 2.
    amplitudes : ndarray
        Peak amplitude of each bin (the DC bin is the mean, not doubled).
    fundamental_hz : float
        Fundamental frequency.
    cycles : int
        Fundamental cycles in the window; harmonic h is bin ``h * cycles``.
    window_samples : int
        Samples in the window (the last ones of the signal).
    """

    frequencies_hz: np.ndarray
    amplitudes: np.ndarray
    fundamental_hz: float
    cycles: int
    window_samples: int

    @property
    def max_harmonic(self) -> int:
        """Highest harmonic order below or at the Nyquist frequency."""
        return (len(self.amplitudes) - 1) // self.cycles

    @property
    def harmonics(self) -> np.ndarray:
        """Amplitudes of harmonics h = 0 (DC), 1 (fundamental), ..., `max_harmonic`."""
        return self.amplitudes[:: self.cycles][: self.max_harmonic + 1]

    def harmonic(self, order: int) -> float:
        """Amplitude of harmonic `order` (0 is DC)."""
        if not 0 <= order <= self.max_harmonic:
            raise ValueError(f"harmonic order must be in [0, {self.max_harmonic}], got {order}")
        return float(self.amplitudes[order * self.cycles])


@dataclass(frozen=True, eq=False)
class ThdResult:
    """Distortion figures of a waveform; see the module docstring for the definitions.

    Attributes
    ----------
    thd : float
        IEC 61000-4-7 / IEEE 519 THD of harmonics 2 .. `max_harmonic` (a ratio, not %).
    thd_switching : float or None
        Distortion in the switching-frequency bands; None without a switching frequency or
        with ``include_sidebands=False``.
    thd_total : float or None
        All distortion above the fundamental up to `total_limit_hz`; None with
        ``include_sidebands=False``.
    fundamental : float
        Peak amplitude ``V_1`` of the fundamental.
    dc : float
        Mean of the window (excluded from every figure).
    harmonics : ndarray
        Amplitudes of harmonics 0 .. `max_harmonic` (index = order; 0 is DC).
    max_harmonic : int
        H of `thd`.
    switching_bands : ndarray
        Per band j = 1, 2, ...: ``sqrt(sum of V_f^2 in band j) / V_1`` (empty when not
        computed); ``thd_switching = sqrt(sum(switching_bands**2))``.
    switching_frequency_hz, sideband_halfwidth_hz, total_limit_hz : float or None
        The parameters the figures were computed with.
    spectrum : HarmonicSpectrum
        The full spectrum.
    """

    thd: float
    thd_switching: float | None
    thd_total: float | None
    fundamental: float
    dc: float
    harmonics: np.ndarray
    max_harmonic: int
    switching_bands: np.ndarray
    switching_frequency_hz: float | None
    sideband_halfwidth_hz: float | None
    total_limit_hz: float | None
    spectrum: HarmonicSpectrum


def _window_samples(sample_time: float, fundamental_hz: float, cycles: int) -> int:
    exact = cycles / (fundamental_hz * sample_time)
    count = round(exact)
    if count < 2 or abs(exact - count) > _SYNC_TOLERANCE:
        raise ValueError(
            f"{cycles} cycles of {fundamental_hz:g} Hz span {exact:.9g} samples of "
            f"{sample_time:g} s, not an integer: choose a number of cycles (or a sample time) "
            "that makes the window a whole number of samples, as IEC 61000-4-7's synchronised "
            "sampling requires"
        )
    return int(count)


def harmonic_spectrum(
    signal: np.ndarray, sample_time: float, fundamental_hz: float, cycles: int
) -> HarmonicSpectrum:
    """Amplitude spectrum of the last `cycles` fundamental cycles of a signal.

    Parameters
    ----------
    signal : array_like, shape (n,)
        Uniformly sampled waveform.
    sample_time : float
        Sampling interval in s.
    fundamental_hz : float
        Fundamental frequency f_1.
    cycles : int
        Whole cycles of f_1 in the window; ``cycles / (fundamental_hz * sample_time)`` must be
        an integer number of samples (rectangular window, synchronised sampling).

    Returns
    -------
    HarmonicSpectrum
        Bins every ``fundamental_hz / cycles``; ``.harmonics[h]`` is the amplitude of
        harmonic h.

    Raises
    ------
    ValueError
        If the window is not a whole number of samples, the signal is shorter than the window,
        or an argument is invalid.

    Examples
    --------
    >>> t = np.arange(3000) / 50e3  # 60 ms at 50 kHz
    >>> s = harmonic_spectrum(np.sin(2 * np.pi * 50 * t), 1 / 50e3, 50.0, cycles=3)
    >>> round(s.harmonic(1), 12), float(s.frequencies_hz[1])
    (1.0, 16.666666666666668)
    """
    sample_time = _positive("sample_time", sample_time)
    fundamental_hz = _positive("fundamental_hz", fundamental_hz)
    if isinstance(cycles, bool) or not isinstance(cycles, numbers.Integral) or cycles < 1:
        raise ValueError(f"cycles must be a positive integer, got {cycles!r}")
    cycles = int(cycles)
    values = np.asarray(signal, dtype=float)
    if values.ndim != 1:
        raise ValueError(f"signal must be one-dimensional, got shape {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError("signal must be finite")
    n = _window_samples(sample_time, fundamental_hz, cycles)
    if values.size < n:
        raise ValueError(
            f"signal has {values.size} samples, fewer than the {n} of {cycles} cycles of "
            f"{fundamental_hz:g} Hz"
        )
    window = values[-n:]
    spectrum = np.abs(np.fft.rfft(window)) / n
    spectrum[1:] *= 2.0
    if n % 2 == 0:
        spectrum[-1] /= 2.0  # the Nyquist bin has no mirror image
    frequencies = np.arange(spectrum.size) * (fundamental_hz / cycles)
    return HarmonicSpectrum(
        frequencies_hz=_readonly(frequencies),
        amplitudes=_readonly(spectrum),
        fundamental_hz=fundamental_hz,
        cycles=cycles,
        window_samples=n,
    )


def _default_cycles(n_samples: int, sample_time: float, fundamental_hz: float) -> int:
    available = int(math.floor(n_samples * sample_time * fundamental_hz + 1e-9))
    for cycles in range(available, 0, -1):
        exact = cycles / (fundamental_hz * sample_time)
        if abs(exact - round(exact)) <= _SYNC_TOLERANCE:
            return cycles
    raise ValueError(
        f"no whole number of {fundamental_hz:g} Hz cycles within the {n_samples} samples of "
        f"{sample_time:g} s spans a whole number of samples; pass cycles explicitly"
    )


def thd(
    signal: np.ndarray,
    sample_time: float,
    fundamental_hz: float,
    max_harmonic: int = 50,
    include_sidebands: bool = True,
    switching_frequency_hz: float | None = None,
    *,
    cycles: int | None = None,
    sideband_halfwidth_hz: float | None = None,
    total_limit_hz: float | None = None,
) -> ThdResult:
    """Total harmonic distortion, and the switching-band and total distortion.

    Parameters
    ----------
    signal : array_like, shape (n,)
        Uniformly sampled waveform; its last `cycles` cycles are analysed.
    sample_time : float
        Sampling interval in s.
    fundamental_hz : float
        Fundamental frequency f_1.
    max_harmonic : int, default 50
        Highest harmonic H of `ThdResult.thd` (IEC 61000-4-7 and IEEE 519 use 50).
    include_sidebands : bool, default True
        Also compute `thd_total` and, with a switching frequency, `thd_switching`.
    switching_frequency_hz : float, optional
        Carrier frequency f_sw (for unipolar PWM the ripple is at 2 f_sw, which is band 2).
    cycles : int, optional
        Window length in fundamental cycles; by default the most whole cycles of the signal
        that span a whole number of samples.
    sideband_halfwidth_hz : float, optional
        Half-width B of each switching band, in (0, f_sw / 2]; f_sw / 2 by default.
    total_limit_hz : float, optional
        Upper frequency of `thd_total`; the Nyquist frequency by default.

    Returns
    -------
    ThdResult
        The figures defined in the module docstring.

    Raises
    ------
    ValueError
        If the window cannot be synchronised, `max_harmonic` is below 2 or above the Nyquist
        frequency, the fundamental is zero (below 1e-10 of the largest bin), or a band
        parameter is invalid.

    Examples
    --------
    >>> t = np.arange(2000) / 100e3
    >>> w = 2 * np.pi * 50 * t
    >>> result = thd(np.sin(w) + 0.1 * np.sin(3 * w), 1 / 100e3, 50.0)
    >>> round(result.thd, 12), round(result.fundamental, 12)
    (0.1, 1.0)
    """
    sample_time = _positive("sample_time", sample_time)
    fundamental_hz = _positive("fundamental_hz", fundamental_hz)
    values = np.asarray(signal, dtype=float)
    if isinstance(max_harmonic, bool) or not isinstance(max_harmonic, numbers.Integral):
        raise ValueError(f"max_harmonic must be an integer >= 2, got {max_harmonic!r}")
    if cycles is None:
        cycles = _default_cycles(values.size, sample_time, fundamental_hz)
    spectrum = harmonic_spectrum(values, sample_time, fundamental_hz, cycles)
    if not 2 <= max_harmonic <= spectrum.max_harmonic:
        raise ValueError(
            f"max_harmonic must be in [2, {spectrum.max_harmonic}] (the Nyquist frequency "
            f"{0.5 / sample_time:g} Hz), got {max_harmonic}"
        )
    harmonics = spectrum.harmonics[: max_harmonic + 1].copy()
    fundamental = float(harmonics[1])
    if not fundamental > _NOISE_FLOOR * float(np.max(spectrum.amplitudes)):
        raise ValueError(
            f"the signal has no fundamental component (V_1 = {fundamental:.3g} is at the "
            "rounding-noise level of its spectrum): THD is undefined"
        )
    distortion = float(np.sqrt(np.sum(harmonics[2:] ** 2)) / fundamental)

    frequencies, amplitudes = spectrum.frequencies_hz, spectrum.amplitudes
    nyquist = 0.5 / sample_time
    bands = np.empty(0)
    thd_switching = thd_total = None
    halfwidth = limit = None
    if switching_frequency_hz is not None:
        switching_frequency_hz = _positive("switching_frequency_hz", switching_frequency_hz)
    if include_sidebands:
        limit = nyquist if total_limit_hz is None else _positive("total_limit_hz", total_limit_hz)
        above = (frequencies > fundamental_hz * (1.0 + 1e-12)) & (frequencies <= limit)
        thd_total = float(np.sqrt(np.sum(amplitudes[above] ** 2)) / fundamental)
        if switching_frequency_hz is not None:
            halfwidth = (
                0.5 * switching_frequency_hz
                if sideband_halfwidth_hz is None
                else _positive("sideband_halfwidth_hz", sideband_halfwidth_hz)
            )
            if halfwidth > 0.5 * switching_frequency_hz:
                raise ValueError(
                    f"sideband_halfwidth_hz must be at most switching_frequency_hz / 2 = "
                    f"{0.5 * switching_frequency_hz:g} Hz (bands must not overlap), got "
                    f"{halfwidth:g}"
                )
            # Half-open bands [j f_sw - B, j f_sw + B) so that touching bands share no bin.
            band_powers = []
            j = 1
            while j * switching_frequency_hz - halfwidth <= frequencies[-1]:
                centre = j * switching_frequency_hz
                inside = (frequencies >= centre - halfwidth) & (frequencies < centre + halfwidth)
                band_powers.append(np.sum(amplitudes[inside] ** 2))
                j += 1
            bands = np.sqrt(np.asarray(band_powers, dtype=float)) / fundamental
            thd_switching = float(np.sqrt(np.sum(bands**2)))
    return ThdResult(
        thd=distortion,
        thd_switching=thd_switching,
        thd_total=thd_total,
        fundamental=fundamental,
        dc=float(harmonics[0]),
        harmonics=_readonly(harmonics),
        max_harmonic=int(max_harmonic),
        switching_bands=_readonly(bands),
        switching_frequency_hz=switching_frequency_hz,
        sideband_halfwidth_hz=halfwidth,
        total_limit_hz=limit,
        spectrum=spectrum,
    )
