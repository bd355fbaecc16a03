"""Where the source checkout is: the repository's root when host/ runs from a clone, and a clear error when not."""

from __future__ import annotations

from pathlib import Path

from host._extras import NeedsCheckout

ROOT = Path(__file__).resolve().parents[1]  # the repository, when host/ runs from a checkout


def checkout(doing: str = "builds firmware from its sources") -> Path:
    """ROOT when the firmware's sources lie beside host/ (a clone, or an editable install of one); NeedsCheckout from
    an installed wheel, whose ROOT is site-packages. `doing` says what the caller wanted the sources for."""
    if (ROOT / "platformio.ini").is_file() and (ROOT / "firmware" / "lib").is_dir():
        return ROOT
    raise NeedsCheckout(doing=doing)
