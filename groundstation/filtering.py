"""Kept where it was promised: `groundstation.filtering.butterworth_lowpass(x, fs_hz, cutoff_hz, order)`.

The code lives in groundstation.core.filtering.
"""

from groundstation.core.filtering import butterworth_lowpass, butterworth_sos

__all__ = ["butterworth_lowpass", "butterworth_sos"]
