"""The Crazyradio dongles a run needs, checked before cflib opens any link, said once in words a lab can act on.

Without this, cflib's radio driver fails every `radio://` link on its own: it logs
"Couldn't load link driver: Cannot find a Crazyradio Dongle" with a traceback per UAV, and each
UAV's connect fails with that text. `check_radios` lists the dongles (USB 1915:7777, as cflib's
own driver finds them), logs each one's firmware version once, and for the URIs whose dongle is
missing or not accessible says what to check: the USB plug, the udev rule, the permissions. A
run where no UAV has its radio raises LinkError with that message (gs prints it once); otherwise
only the UAVs without one fail their connect, each with a short reason.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from dataclasses import dataclass

from groundstation.core.errors import LinkError

log = logging.getLogger(__name__)

CRAZYRADIO_USB_ID = "1915:7777"
MIN_RADIO_FIRMWARE = 0.4  # cflib warns below this ("Radio version <0.4 will be obsoleted soon")
_RADIO_INDEX = re.compile(r"^radio://(\d+|\*)/")
ADVICE = (
    f"check that the Crazyradio is plugged in (lsusb lists {CRAZYRADIO_USB_ID} Nordic Semiconductor), that Bitcraze's "
    "udev rule for it is installed (/etc/udev/rules.d/99-bitcraze.rules, see cflib's 'USB permissions' "
    "installation page; then unplug and re-plug the dongle), and that your user may use it (the plugdev group)"
)


@dataclass(frozen=True)
class Dongle:
    index: int
    version: float | None  # the dongle's firmware version (bcdDevice, as cflib reads it)
    serial: str | None
    access_error: str | None  # the USB device is there but cannot be opened


def list_dongles() -> list[Dongle]:
    """The Crazyradios on USB, in cflib's order (its radio index)."""
    from cflib.drivers.crazyradio import _find_devices  # cflib's own enumeration (pyusb + libusb)

    out = []
    for i, d in enumerate(_find_devices()):
        version = float(f"{d.bcdDevice >> 8:x}.{d.bcdDevice & 0xFF:x}")
        try:
            serial, err = d.serial_number, None
        except Exception as exc:  # noqa: BLE001 - pyusb raises USBError (errno 13) without permission
            serial, err = None, f"{type(exc).__name__}: {exc}"
        out.append(Dongle(i, version, serial, err))
    return out


def _radio_index(uri: str) -> int | None:
    """The dongle index a radio:// URI needs (0 for '*', cflib's pick); None for other links."""
    m = _RADIO_INDEX.match(uri)
    if m is None:
        return None
    return 0 if m[1] == "*" else int(m[1])


def check_radios(uris: Mapping[str, str], dongles=None) -> dict[str, str]:
    """{name: reason} for the UAVs whose Crazyradio is missing or not accessible (logged once);
    LinkError when that is every UAV. `dongles`: for tests, else `list_dongles()`."""
    need = {n: i for n, u in uris.items() if (i := _radio_index(u)) is not None}
    if not need:
        return {}
    if dongles is None:
        try:
            dongles = list_dongles()
        except Exception as exc:  # noqa: BLE001 - no libusb backend, pyusb missing, ...
            return _report(
                uris, {n: f"cannot list USB devices ({type(exc).__name__}: {exc}): is libusb installed?" for n in need}
            )
    for d in dongles:
        if d.access_error is None:
            old = d.version is not None and d.version < MIN_RADIO_FIRMWARE
            log.info(
                "Crazyradio %d: firmware %s, serial %s%s",
                d.index,
                d.version,
                d.serial,
                " (update it: cflib needs 0.4 or later)" if old else "",
            )
    problems: dict[str, str] = {}
    found = f"only {len(dongles)} Crazyradio(s) found" if dongles else "no Crazyradio found"
    for n, i in need.items():
        if i >= len(dongles):
            problems[n] = f"{found} (radio://{i}/... needs Crazyradio {i})"
        elif dongles[i].access_error:
            d = dongles[i]
            problems[n] = f"Crazyradio {i} (firmware {d.version}) is plugged in but cannot be opened ({d.access_error})"
    return _report(uris, problems)


def _report(uris: Mapping[str, str], problems: dict[str, str]) -> dict[str, str]:
    """Each distinct problem once, with the advice: raised when no UAV is left, else logged."""
    if not problems:
        return {}
    by_text: dict[str, list[str]] = {}
    for n, text in problems.items():
        by_text.setdefault(text, []).append(n)
    lines = [f"{text} for {', '.join(sorted(names))}" for text, names in by_text.items()]
    full = "; ".join(lines) + f". {ADVICE[0].upper()}{ADVICE[1:]}."
    if len(problems) == len(uris):
        raise LinkError(full)
    log.error("%s", full)
    return {n: f"{text} (see the error above)" for n, text in problems.items()}


def explain_link_failure(msg: str) -> str | None:
    """cflib's connection-failed text for a missing or inaccessible dongle, in the words above."""
    text = str(msg)
    if "Cannot find a Crazyradio" in text or "Cannot find Crazyradio" in text:
        return f"no Crazyradio found: {ADVICE}"
    if "Access denied" in text or "insufficient permissions" in text:
        return f"the Crazyradio cannot be opened (USB access denied): {ADVICE}"
    return None
