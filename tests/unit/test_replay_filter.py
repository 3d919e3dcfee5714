"""The replay's scipy-free post-filter (analysis.replay_filter) gives core.filtering's numbers."""

import subprocess
import sys

import numpy as np
import pytest

from groundstation.analysis.replay_filter import lowpass, padlen
from groundstation.core.errors import ConfigError
from groundstation.core.filtering import _padlen, butterworth_lowpass, butterworth_sos


@pytest.mark.parametrize(
    ("order", "fs_hz", "cutoff_hz"), [(4, 20.0, 5.0), (1, 20.0, 1.0), (3, 100.0, 3.0), (5, 20.0, 0.3)]
)
def test_lowpass_equals_butterworth_lowpass_to_rounding_edges_and_nan_stretches_included(order, fs_hz, cutoff_hz):
    rng = np.random.default_rng(order)
    x = np.cumsum(rng.normal(size=(1500, 2, 3)), axis=0) + rng.normal(size=(1500, 2, 3))
    x[100:130, 0, 1] = np.nan  # a gap: each finite stretch on its own
    x[:7, 1, 2] = np.nan  # a stretch shorter than the padding stays unfiltered
    x[1490:, 1, 0] = np.nan
    got, ref = lowpass(x, fs_hz, cutoff_hz, order), butterworth_lowpass(x, fs_hz, cutoff_hz, order)
    assert padlen(order) == _padlen(butterworth_sos(fs_hz, cutoff_hz, order))
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    assert np.nanmax(np.abs(got - ref)) <= 1e-12 * (np.nanmax(x) - np.nanmin(x))


def test_columns_filtered_a_few_at_a_time_are_bitwise_each_column_filtered_alone():
    from groundstation.analysis import replay_filter

    rng = np.random.default_rng(9)
    x = np.cumsum(rng.normal(size=(3000, 7, 3)), axis=0)  # 21 columns: batches of 8, 8 and 5
    assert x.shape[1] * x.shape[2] > 2 * replay_filter._COLUMNS_AT_ONCE
    got = lowpass(x, 20.0, 5.0, 4)
    for i in range(7):
        for c in range(3):
            np.testing.assert_array_equal(got[:, i, c], lowpass(x[:, i, c], 20.0, 5.0, 4))


def test_a_series_not_longer_than_the_padding_comes_back_unfiltered_and_bad_settings_name_their_key():
    x = np.arange(15.0)
    np.testing.assert_array_equal(lowpass(x, 20.0, 5.0, 4), butterworth_lowpass(x, 20.0, 5.0, 4))
    with pytest.raises(ConfigError, match="replay.cutoff_hz"):
        lowpass(x, 20.0, 10.0, 4)
    with pytest.raises(ConfigError, match="replay.filter_order"):
        lowpass(x, 20.0, 5.0, 0)


def test_the_post_filter_runs_without_importing_scipy_signal():
    code = (
        "import sys, numpy as np\n"
        "from groundstation.analysis.replay_filter import lowpass\n"
        "lowpass(np.random.default_rng(0).normal(size=(500, 3)), 20.0, 5.0, 4)\n"
        "print('scipy.signal' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
