"""The replay's zero-phase Butterworth low-pass (groundstation.core.filtering)."""

import numpy as np
import pytest
from scipy import signal

from groundstation.core.errors import ConfigError
from groundstation.core.filtering import butterworth_lowpass, butterworth_sos

FS, FC, ORDER = 20.0, 5.0, 4


def steady_gain(f_hz: float, n: int = 4000) -> tuple[float, np.ndarray, np.ndarray]:
    t = np.arange(n) / FS
    x = np.sin(2 * np.pi * f_hz * t)
    y = butterworth_lowpass(x, FS, FC, ORDER)
    mid = slice(n // 4, 3 * n // 4)  # away from the edges
    # least-squares amplitude and phase of y against sin/cos at f
    basis = np.c_[np.sin(2 * np.pi * f_hz * t[mid]), np.cos(2 * np.pi * f_hz * t[mid])]
    (a, b), *_ = np.linalg.lstsq(basis, y[mid], rcond=None)
    return float(np.hypot(a, b)), np.arctan2(b, a), y


def test_the_designed_filter_is_3_db_down_at_the_cutoff():
    sos = butterworth_sos(FS, FC, ORDER)
    _, h = signal.sosfreqz(sos, worN=[FC], fs=FS)
    assert 20 * np.log10(abs(h[0])) == pytest.approx(-3.0103, abs=1e-3)


def test_the_zero_phase_filter_has_the_squared_magnitude_half_amplitude_at_the_cutoff():
    gain, _, _ = steady_gain(FC)
    assert gain == pytest.approx(0.5, abs=2e-3)  # |H(fc)|^2 = 1/2: -3 dB per pass, -6.02 dB in total


def test_the_zero_phase_filter_passes_low_frequencies_and_stops_high_ones():
    assert steady_gain(0.5)[0] == pytest.approx(1.0, abs=2e-3)
    assert steady_gain(8.0)[0] < 0.01


@pytest.mark.parametrize("f_hz", [0.3, 1.0, 3.0, 5.0])
def test_the_filter_has_no_phase_lag(f_hz):
    _, phase, _ = steady_gain(f_hz)
    assert abs(phase) < 1e-3  # radians


def test_the_filter_matches_scipys_reference_design_and_sosfiltfilt():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(500, 4, 3))
    ref = signal.sosfiltfilt(signal.butter(ORDER, FC / (FS / 2), output="sos"), x, axis=0)
    assert np.allclose(butterworth_lowpass(x, FS, FC, ORDER), ref, rtol=0, atol=1e-12)
    b, a = signal.butter(ORDER, FC / (FS / 2))
    ba = signal.filtfilt(b, a, x[:, 0, 0])
    assert np.allclose(butterworth_lowpass(x[:, 0, 0], FS, FC, ORDER), ba, atol=1e-8)


def test_nans_stay_where_they_are_and_do_not_spread():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(300, 2))
    x[100:110, 0] = np.nan
    y = butterworth_lowpass(x, FS, FC, ORDER)
    assert np.array_equal(np.isnan(y), np.isnan(x))
    sos = butterworth_sos(FS, FC, ORDER)
    assert np.allclose(y[110:, 0], signal.sosfiltfilt(sos, x[110:, 0]))
    assert np.allclose(y[:, 1], signal.sosfiltfilt(sos, x[:, 1]))


def test_a_stretch_too_short_to_filter_is_returned_unfiltered():
    x = np.r_[np.arange(10.0), np.nan, np.ones(200)]
    y = butterworth_lowpass(x, FS, FC, ORDER)
    assert np.array_equal(y[:10], x[:10])


def test_a_cutoff_at_or_above_nyquist_or_a_bad_order_raises_config_error():
    with pytest.raises(ConfigError, match="cutoff_hz"):
        butterworth_lowpass(np.zeros(100), FS, 10.0, ORDER)
    with pytest.raises(ConfigError, match="filter_order"):
        butterworth_lowpass(np.zeros(100), FS, FC, 0)


def test_the_promised_name_groundstation_filtering_butterworth_lowpass_still_works_by_keyword():
    from groundstation import filtering

    x = np.sin(np.linspace(0, 20, 400)) + 0.1 * np.cos(np.linspace(0, 900, 400))
    got = filtering.butterworth_lowpass(x, fs_hz=20.0, cutoff_hz=5.0, order=4)
    assert np.array_equal(got, butterworth_lowpass(x, 20.0, 5.0, 4))
